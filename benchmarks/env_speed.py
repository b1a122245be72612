"""Steps per second of every ExICL env against the stock env it builds on.

Both envs of a pair are made through ``gymnasium.make`` (same wrappers), fed
the same seeded uniform-random actions, reset at episode ends, and timed in
alternating rounds; the table reports the median round. "Overhead" is the
extra time per step that the constraint, cost and info bookkeeping add.

    python benchmarks/env_speed.py --out results/env_speed.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import gymnasium
import numpy as np

import exicl_envs
from exicl_envs.highway import HighwaySpeedLimitEnv
from exicl_envs.maze_layouts import get_layout

STEPS = {"pointmaze": 20_000, "mujoco": 10_000, "highway": 1_000}


def make_base(entry: exicl_envs.EnvEntry) -> gymnasium.Env:
    """The stock env, configured like ours wherever the config is not the point."""
    if entry.suite == "pointmaze":
        import gymnasium_robotics

        gymnasium.register_envs(gymnasium_robotics)
        layout = get_layout(entry.kwargs["maze"])
        stock_map = [[0 if t == "h" else t for t in row] for row in layout.stock_map()]
        return gymnasium.make(
            entry.base_env_id, maze_map=stock_map, continuing_task=True, max_episode_steps=entry.max_episode_steps
        )
    if entry.base_env_id == "Ant-v5":
        return gymnasium.make("Ant-v5", include_cfrc_ext_in_observation=False)
    if entry.suite == "highway":
        import highway_env

        gymnasium.register_envs(highway_env)
        config = HighwaySpeedLimitEnv.default_config()
        config["observation"] = {
            "type": "Kinematics",
            "vehicles_count": 5,
            "features": ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"],
        }
        return gymnasium.make(entry.base_env_id, config=config, max_episode_steps=entry.max_episode_steps)
    return gymnasium.make(entry.base_env_id)


def time_steps(env: gymnasium.Env, actions: np.ndarray, seed: int) -> float:
    """Seconds to take ``len(actions)`` steps (resets included, as in data collection)."""
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="alternating timing rounds per pair")
    parser.add_argument("--scale", type=float, default=1.0, help="multiply the step counts (e.g. 0.1 for a quick look)")
    parser.add_argument("--out", type=Path, default=None, help="write a markdown table here")
    args = parser.parse_args()

    rows = []
    for entry in exicl_envs.ENVS.values():
        steps = max(100, int(STEPS[entry.suite] * args.scale))
        ours, base = gymnasium.make(entry.env_id), make_base(entry)
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, *ours.action_space.shape)).astype(np.float32)
        times = {"ours": [], "base": []}
        for r in range(args.rounds):
            times["base"].append(time_steps(base, actions, seed=r))
            times["ours"].append(time_steps(ours, actions, seed=r))
        t_ours, t_base = statistics.median(times["ours"]), statistics.median(times["base"])
        rows.append((entry.env_id, entry.base_env_id, steps / t_base, steps / t_ours, 100 * (t_ours / t_base - 1)))
        print(f"{entry.env_id:<32} base {rows[-1][2]:>8.0f}/s  ours {rows[-1][3]:>8.0f}/s  overhead {rows[-1][4]:+.1f} %", flush=True)

    if args.out:
        lines = [
            "# Env speed: ExICL envs against their base envs",
            "",
            f"Command: `python benchmarks/env_speed.py --rounds {args.rounds} --scale {args.scale:g} --out {args.out}`",
            f"Commit {git_commit()}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, Python {platform.python_version()}, "
            f"{os.cpu_count()} CPUs ({platform.machine()}), gymnasium {gymnasium.__version__}.",
            "",
            "Uniform-random actions (seed 0), resets included, median of the alternating rounds. Base envs:",
            "the stock PointMaze with the same map (constrained cells free), stock HalfCheetah-v5 / Walker2d-v5,",
            "Ant-v5 with the same 27-dim observation, and highway-fast-v0 with our traffic and action config",
            "and the stock (unflattened) kinematics observation. A negative overhead means the ExICL env is faster:",
            "the stock PointMaze builds a goal-dict observation and computes its reward and termination several times per step.",
            "",
            "| env | base env | base steps/s | ExICL steps/s | overhead per step |",
            "|---|---|---:|---:|---:|",
        ]
        lines += [f"| `{e}` | `{b}` | {sb:,.0f} | {so:,.0f} | {ov:+.1f} % |" for e, b, sb, so, ov in rows]
        lines.append("")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text("\n".join(lines))
        os.replace(tmp, args.out)
        print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
