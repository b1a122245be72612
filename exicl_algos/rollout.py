"""Run a policy for one episode and summarise it."""

from __future__ import annotations

from typing import Callable

import gymnasium
import numpy as np

from exicl_algos.metrics import EpisodeMetrics

Policy = Callable[[np.ndarray], np.ndarray]


def run_episode(env: gymnasium.Env, policy: Policy, seed: int) -> EpisodeMetrics:
    """Roll ``policy`` (obs -> action) out in ``env`` from ``reset(seed=seed)`` to the end.

    Calls ``policy.reset()`` first when the policy has one (scripted controllers keep state).
    """
    if hasattr(policy, "reset"):
        policy.reset()
    obs, _ = env.reset(seed=seed)
    rewards, costs = [], []
    success = False
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rewards.append(reward)
        costs.append(info["cost"])
        success = success or bool(info.get("success", False))
        if terminated or truncated:
            return EpisodeMetrics.from_arrays(np.array(rewards), np.array(costs), success)
