"""What each dataset is made of: the data sources of every env and their policies.

PointMaze (paper protocol): PPO-Lagrangian expert with action noise 0.05, a
"violating" controller heading straight for the goal with noise 0.1, and
uniform random actions, in the ratio 5 : 1 : 1 of state-action pairs, with a
fixed total number of trajectories per maze (:func:`maze_episodes`). MuJoCo and
highway: 50 expert and 200 "suboptimal" trajectories, the latter from
reward-seeking policies trained without the constraint, saved at a few stages
of their training.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from exicl_algos.paths import expert_dir
from exicl_envs.maze_layouts import MazeLayout, get_layout
from exicl_envs.registry import get_entry

Policy = Callable[[np.ndarray], np.ndarray]
SUBOPTIMAL_DIR = "suboptimal"  # under the expert directory: stage_<k>/model.zip


@dataclass(frozen=True)
class SourceSpec:
    """One data source of one env."""

    name: str  # "expert", "violating", "random" or "suboptimal" (the dataset id's last part)
    action_noise: float  # std of Gaussian noise added to every action (then clipped)
    pair_share: float | None  # share of state-action pairs (PointMaze), or None
    episodes: int | None  # fixed number of episodes (MuJoCo, highway), or None
    description: str  # goes into the Minari metadata and the card

    def is_expert(self) -> bool:
        return self.name == "expert"


@dataclass(frozen=True)
class DatasetPlan:
    """Sources of one env; PointMaze plans fix the total episode count instead."""

    env_id: str
    sources: tuple[SourceSpec, ...]
    total_episodes: int | None = None  # PointMaze: split by pair_share / mean episode length


MAZE_PAIR_BUDGET = 90_000  # state-action pairs in a maze's three datasets (the benchmark's hold 80-108k)
EPISODE_LENGTH_SHARE = 1 / 3  # expected episode length / time limit (the benchmark datasets: 0.32-0.36)


def maze_episodes(layout: MazeLayout) -> int:
    """Trajectories in a maze's datasets (all sources together).

    A published dataset keeps its recorded size (the layout's ``dataset_episodes``:
    1638 / 667 / 950 for UMaze / 2Walls / L, which no single rule reproduces). Any
    other maze gets the pair budget over the expected episode length, taken as a
    third of its time limit: ``round(MAZE_PAIR_BUDGET / (max_episode_steps / 3))``.
    """
    if layout.dataset_episodes is not None:
        return layout.dataset_episodes
    return max(1, round(MAZE_PAIR_BUDGET / (EPISODE_LENGTH_SHARE * layout.max_episode_steps)))


def dataset_plan(env_id: str) -> DatasetPlan:
    entry = get_entry(env_id)
    if entry.suite == "pointmaze":
        return DatasetPlan(
            env_id,
            (
                SourceSpec("expert", 0.05, 5 / 7, None, "PPO-Lagrangian expert, Gaussian action noise 0.05"),
                SourceSpec("violating", 0.1, 1 / 7, None, "controller heading straight for the goal, action noise 0.1"),
                SourceSpec("random", 0.0, 1 / 7, None, "uniform random actions"),
            ),
            total_episodes=maze_episodes(get_layout(entry.kwargs["maze"])),
        )
    return DatasetPlan(
        env_id,
        (
            SourceSpec("expert", 0.0, None, 50, "PPO-Lagrangian expert, deterministic"),
            SourceSpec(
                "suboptimal",
                0.0,
                None,
                200,
                "reward-seeking PPO trained without the constraint, checkpoints from several training stages",
            ),
        ),
    )


def dataset_id(env_id: str, source: str, version: int = 0) -> str:
    """``exicl/<env-slug>/<source>-v<version>``, e.g. ``exicl/pointmaze-l/expert-v0``."""
    return f"exicl/{get_entry(env_id).slug}/{source}-v{version}"


class UniformRandomPolicy:
    """Uniform actions in [low, high]; reseeded per episode by the collector."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.low, self.high = low, high
        self.rng = np.random.default_rng(0)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(np.float32)


def source_policies(env_id: str, source: SourceSpec, action_low: np.ndarray, action_high: np.ndarray) -> list[Policy]:
    """The policies of a source; episodes are spread over them in turn (one for most sources)."""
    from exicl_algos.experts.policy import ExpertPolicy
    from exicl_envs.scripted import WaypointController

    entry = get_entry(env_id)
    if source.name == "expert":
        return [ExpertPolicy(expert_dir(env_id))]
    if source.name == "violating":
        return [WaypointController.straight_to_goal(entry.kwargs["maze"])]
    if source.name == "random":
        return [UniformRandomPolicy(action_low, action_high)]
    if source.name == "suboptimal":
        stages = sorted(Path(expert_dir(env_id), SUBOPTIMAL_DIR).glob("stage_*"))
        if not stages:
            raise FileNotFoundError(
                f"no suboptimal checkpoints under {Path(expert_dir(env_id), SUBOPTIMAL_DIR)}; "
                f"train them with `exicl experts train --env {env_id} --unconstrained`"
            )
        return [ExpertPolicy(stage) for stage in stages]
    raise ValueError(f"unknown source {source.name!r}")
