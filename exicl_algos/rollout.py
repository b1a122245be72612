"""Run a policy for one episode and summarise it."""

from __future__ import annotations

from typing import Callable

import gymnasium
import numpy as np

from exicl_algos.metrics import EpisodeMetrics

Policy = Callable[[np.ndarray], np.ndarray]


def run_episode(
    env: gymnasium.Env,
    policy: Policy,
    seed: int,
    action_noise: float = 0.0,
    noise_rng: np.random.Generator | None = None,
) -> EpisodeMetrics:
    """Roll ``policy`` (obs -> action) out in ``env`` from ``reset(seed=seed)`` to the end.

    ``action_noise`` adds N(0, sigma^2) to every action (then clips to the action
    space), drawn from ``noise_rng`` (default: seeded with ``seed``). Calls
    ``policy.reset()`` first when the policy has one (scripted controllers keep state).
    """
    if hasattr(policy, "reset"):
        policy.reset()
    rng = noise_rng if noise_rng is not None else np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=seed)
    rewards, costs = [], []
    success = crashed = False
    while True:
        action = np.asarray(policy(obs), dtype=np.float64)
        if action_noise > 0:
            action = np.clip(action + rng.normal(0.0, action_noise, action.shape), low, high)
        obs, reward, terminated, truncated, info = env.step(action.astype(env.action_space.dtype))
        rewards.append(reward)
        costs.append(info["cost"])
        success = success or bool(info.get("success", False))
        crashed = crashed or bool(info.get("crashed", False))
        if terminated or truncated:
            return EpisodeMetrics.from_arrays(np.array(rewards), np.array(costs), success, crashed)
