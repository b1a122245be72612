"""Constrained Gymnasium environments for inverse constraint learning.

``import exicl_envs`` registers every id under the ``ExICL/`` namespace::

    import gymnasium, exicl_envs
    env = gymnasium.make("ExICL/PointMaze-L-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["cost"]  # ground-truth 0.0 / 1.0

The same ground truth is available offline, vectorised over observations, as
:func:`ground_truth_cost`.

The development mazes (``exicl_envs/mazes/dev/``, ids in ``DEV_ENV_IDS``, for tuning only)
and PointMaze layouts registered with ``exicl mazes add FILE`` (JSON, see
:mod:`exicl_envs.maze_layouts`) are registered too, as ``ExICL/PointMaze-<name>-v0``;
a damaged user layout file is skipped with a warning that names it. ``ENV_IDS`` is the
benchmark alone.
"""

from exicl_envs.notices import drop_adroit_notice

drop_adroit_notice()  # before gymnasium-robotics is first imported (by the registry)

from exicl_envs.constraint import GroundTruthConstraint  # noqa: E402
from exicl_envs.registry import (  # noqa: E402
    DEV_ENV_IDS,
    ENV_IDS,
    ENVS,
    EnvEntry,
    constraint_description,
    get_entry,
    ground_truth_cost,
    register_all,
)

register_all()

__all__ = [
    "DEV_ENV_IDS",
    "ENV_IDS",
    "ENVS",
    "EnvEntry",
    "GroundTruthConstraint",
    "constraint_description",
    "get_entry",
    "ground_truth_cost",
    "register_all",
]
