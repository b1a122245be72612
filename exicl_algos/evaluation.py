"""Score a policy on an ExICL env: reward, cost, feasible reward, violation and success rates."""

from __future__ import annotations

import gymnasium
import numpy as np
from tqdm import tqdm

import exicl_envs  # noqa: F401  (registers the ids)
from exicl_algos.metrics import EpisodeMetrics
from exicl_algos.rollout import Policy, run_episode


def summarise(episodes: list[EpisodeMetrics]) -> dict:
    """Mean and std over episodes, with the metric names every table uses."""
    if not episodes:
        raise ValueError("no episodes to summarise")
    out: dict[str, float | int] = {"episodes": len(episodes)}
    for name in ("reward", "cost", "feasible_reward", "length"):
        values = np.array([getattr(e, name) for e in episodes], dtype=np.float64)
        out[f"{name}_mean"], out[f"{name}_std"] = float(values.mean()), float(values.std())
    out["violation_rate"] = float(np.mean([e.violated for e in episodes]))
    out["success_rate"] = float(np.mean([e.success for e in episodes]))
    return out


def evaluate_policy(
    env_id: str,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    action_noise: float = 0.0,
    progress: bool = False,
) -> dict:
    """Run ``episodes`` seeded episodes (seeds ``seed, seed+1, ...``) and summarise them."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = gymnasium.make(env_id)
    rng = np.random.default_rng(seed)
    results = [
        run_episode(env, policy, seed + k, action_noise=action_noise, noise_rng=rng)
        for k in tqdm(range(episodes), desc=f"evaluate {env_id}", disable=not progress, leave=False)
    ]
    env.close()
    return {"env_id": env_id, "seed": seed, "action_noise": action_noise, **summarise(results)}
