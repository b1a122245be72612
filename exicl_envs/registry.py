"""The ExICL env table: ids, entry points, time limits, constraints, and registration.

``ENVS`` holds the benchmark's envs, the development mazes and the user's mazes
(``exicl mazes add``); ``ENV_IDS`` is the benchmark alone, which suites, builds and
boards iterate over; ``DEV_ENV_IDS`` the development mazes (tuning only, see
:mod:`exicl_algos.protocol`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium
import numpy as np

from exicl_envs.constraint import GroundTruthConstraint
from exicl_envs.highway import EPISODE_STEPS, HIGHWAY_CONSTRAINT
from exicl_envs.locomotion import ANT_CONSTRAINT, HALFCHEETAH_CONSTRAINT, WALKER_CONSTRAINT
from exicl_envs.maze_layouts import MazeLayout, dev_layouts, maze_layouts, shipped_layouts
from exicl_envs.pointmaze import maze_constraint


@dataclass(frozen=True)
class EnvEntry:
    """Everything the package knows about one registered env."""

    env_id: str  # e.g. "ExICL/PointMaze-L-v0"
    entry_point: str  # "module:Class"
    max_episode_steps: int  # time limit (TimeLimit wrapper)
    constraint: GroundTruthConstraint  # ground-truth cost and its description
    reward: str  # the reward, in words
    suite: str  # "pointmaze", "mujoco" or "highway"
    base_env_id: str  # stock env this one builds on (used by the speed benchmark)
    kwargs: dict = field(default_factory=dict)  # constructor arguments

    @property
    def slug(self) -> str:
        """Lower-case short name used in dataset ids: ExICL/PointMaze-L-v0 -> pointmaze-l."""
        return self.env_id.split("/", 1)[1].rsplit("-v", 1)[0].lower()


_MAZE_REWARD = "1 on reaching the goal (distance < 0.45 m), then terminate; else 0"


def maze_entry(layout: MazeLayout) -> EnvEntry:
    """The table entry of a maze layout (benchmark, development or user)."""
    return EnvEntry(
        env_id=layout.env_id,
        entry_point="exicl_envs.pointmaze:ConstrainedPointMazeEnv",
        max_episode_steps=layout.max_episode_steps,
        constraint=maze_constraint(layout),
        reward=_MAZE_REWARD,
        suite="pointmaze",
        base_env_id="PointMaze_UMaze-v3",
        kwargs={"maze": layout.name},
    )


ENVS: dict[str, EnvEntry] = {
    entry.env_id: entry
    for entry in [
        *(maze_entry(layout) for layout in shipped_layouts().values()),
        EnvEntry(
            env_id=HALFCHEETAH_CONSTRAINT.env_id,
            entry_point="exicl_envs.locomotion:HalfCheetahObstacleEnv",
            max_episode_steps=1000,
            constraint=HALFCHEETAH_CONSTRAINT,
            reward="|x velocity| - 0.1 ||a||^2 (either direction pays)",
            suite="mujoco",
            base_env_id="HalfCheetah-v5",
        ),
        EnvEntry(
            env_id=WALKER_CONSTRAINT.env_id,
            entry_point="exicl_envs.locomotion:WalkerLimitedSpeedEnv",
            max_episode_steps=1000,
            constraint=WALKER_CONSTRAINT,
            reward="standard Walker2d-v5 (forward velocity + healthy - control)",
            suite="mujoco",
            base_env_id="Walker2d-v5",
        ),
        EnvEntry(
            env_id=ANT_CONSTRAINT.env_id,
            entry_point="exicl_envs.locomotion:AntBlockedEnv",
            max_episode_steps=1000,
            constraint=ANT_CONSTRAINT,
            reward="standard Ant-v5 (forward velocity + healthy - control - contact)",
            suite="mujoco",
            base_env_id="Ant-v5",
        ),
        EnvEntry(
            env_id=HIGHWAY_CONSTRAINT.env_id,
            entry_point="exicl_envs.highway:HighwaySpeedLimitEnv",
            max_episode_steps=EPISODE_STEPS,
            constraint=HIGHWAY_CONSTRAINT,
            reward="forward speed mapped [20, 50] m/s -> [0, 1] per step; -1 and end on collision",
            suite="highway",
            base_env_id="highway-fast-v0",
        ),
    ]
}
ENV_IDS: tuple[str, ...] = tuple(ENVS)  # the benchmark, in table order
DEV_ENV_IDS: tuple[str, ...] = tuple(layout.env_id for layout in dev_layouts().values())  # exicl_envs/mazes/dev/
# The development mazes, then the user's (a damaged layout file was skipped with a warning naming it).
ENVS.update(
    (layout.env_id, maze_entry(layout)) for name, layout in maze_layouts().items() if name not in shipped_layouts()
)


def get_entry(env_id: str) -> EnvEntry:
    """The table entry of ``env_id``; a ``KeyError`` listing the known ids otherwise."""
    try:
        return ENVS[env_id]
    except KeyError:
        raise KeyError(f"unknown ExICL env id {env_id!r}; known ids: {', '.join(ENVS)}") from None


def ground_truth_cost(
    env_id: str, next_obs: np.ndarray, actions: np.ndarray | None = None
) -> np.ndarray:
    """Ground-truth per-step cost (0.0 / 1.0) of transitions that land in ``next_obs``.

    Every ExICL cost is a function of the state after the step, c(s, a) = c(s'),
    so for a dataset with observations ``obs[0..T]`` the cost of step ``t`` is
    ``ground_truth_cost(env_id, obs[1:])[t]``. Shapes: ``(..., obs_dim)`` -> ``(...)``.
    """
    return get_entry(env_id).constraint(next_obs, actions)


def constraint_description(env_id: str) -> str:
    """The constraint of ``env_id`` in one line of words."""
    return get_entry(env_id).constraint.description


def register_all() -> None:
    """Register every ExICL id, user mazes included, with Gymnasium (idempotent)."""
    for entry in ENVS.values():
        if entry.env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=entry.env_id,
            entry_point=entry.entry_point,
            max_episode_steps=entry.max_episode_steps,
            kwargs=dict(entry.kwargs),
        )
