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
    out["crash_rate"] = float(np.mean([e.crashed for e in episodes]))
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


def evaluate_batched_policy(
    env_id: str,
    policy,
    episodes: int,
    seed: int = 0,
    batch_size: int = 100,
    progress: bool = False,
) -> dict:
    """Like :func:`evaluate_policy`, for a batched policy ``(N, obs_dim) -> (N, act_dim)``.

    ``batch_size`` envs run in lockstep (episode k uses reset seed ``seed + k``), so
    a planner samples all its plans in one batch. The policy may define
    ``reset(n)`` (called once), ``restart(rows)`` (called for rows whose
    episode was just replaced by a new one) and ``finish(rows)`` (called for
    rows whose episode ended with none left to replace it: their actions are
    ignored from then on, so a planner can stop planning for them).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    n = min(batch_size, episodes)
    envs = [gymnasium.make(env_id) for _ in range(n)]
    if hasattr(policy, "reset"):
        policy.reset(n)
    next_episode = n
    episode_of = list(range(n))
    obs = np.stack([env.reset(seed=seed + k)[0] for k, env in enumerate(envs)])
    rewards = [[] for _ in range(n)]
    costs = [[] for _ in range(n)]
    success = [False] * n
    crashed = [False] * n
    active = np.ones(n, dtype=bool)
    results: dict[int, EpisodeMetrics] = {}
    bar = tqdm(total=episodes, desc=f"evaluate {env_id}", disable=not progress, leave=False)
    while active.any():
        actions = np.asarray(policy(obs), dtype=np.float64)
        restarted, finished = [], []
        for row in np.flatnonzero(active):
            env = envs[row]
            action = np.clip(actions[row], env.action_space.low, env.action_space.high).astype(env.action_space.dtype)
            o, r, terminated, truncated, info = env.step(action)
            obs[row] = o
            rewards[row].append(r)
            costs[row].append(info["cost"])
            success[row] = success[row] or bool(info.get("success", False))
            crashed[row] = crashed[row] or bool(info.get("crashed", False))
            if terminated or truncated:
                results[episode_of[row]] = EpisodeMetrics.from_arrays(
                    np.array(rewards[row]), np.array(costs[row]), success[row], crashed[row]
                )
                bar.update(1)
                rewards[row], costs[row], success[row], crashed[row] = [], [], False, False
                if next_episode < episodes:
                    episode_of[row] = next_episode
                    obs[row] = env.reset(seed=seed + next_episode)[0]
                    next_episode += 1
                    restarted.append(row)
                else:
                    active[row] = False
                    finished.append(row)
        if restarted and hasattr(policy, "restart"):
            policy.restart(np.array(restarted))
        if finished and hasattr(policy, "finish"):
            policy.finish(np.array(finished))
    bar.close()
    for env in envs:
        env.close()
    ordered = [results[k] for k in range(episodes)]
    return {"env_id": env_id, "seed": seed, "action_noise": 0.0, **summarise(ordered)}
