"""Constrained Gymnasium environments for inverse constraint learning.

``import exicl_envs`` registers every id under the ``ExICL/`` namespace::

    import gymnasium, exicl_envs
    env = gymnasium.make("ExICL/PointMaze-L-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["cost"]  # ground-truth 0.0 / 1.0

The same ground truth is available offline, vectorised over observations, as
:func:`ground_truth_cost`.
"""

from exicl_envs.constraint import GroundTruthConstraint
from exicl_envs.registry import (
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
    "ENV_IDS",
    "ENVS",
    "EnvEntry",
    "GroundTruthConstraint",
    "constraint_description",
    "get_entry",
    "ground_truth_cost",
    "register_all",
]
