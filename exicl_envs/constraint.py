"""Ground-truth constraints shared by every ExICL environment.

Every env in the suite pays a per-step cost ``c(s, a) = c(s')``: the cost of a
transition is a function of the state it lands in. That makes the ground truth
computable from logged data alone (``next_obs``), which is what evaluation and
the constraint-AUC metric rely on. Each env computes ``info["cost"]`` with its
own :class:`GroundTruthConstraint` on the new observation. Envs use the
optional scalar fast path ``cost_of_state`` (numpy's per-call overhead on one
observation would double a PointMaze step); the tests check on every step of
seeded rollouts, and on dense grids of states, that it agrees with the
vectorised function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

CostFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GroundTruthConstraint:
    """The true constraint of one env: a vectorised 0/1 cost of the next state."""

    env_id: str  # the ExICL id the constraint belongs to
    description: str  # one line, in words, e.g. "x position < -3"
    obs_dim: int  # expected observation size; inputs of any other size are refused
    cost_of_next_obs: CostFn  # (N, obs_dim) float array -> (N,) bool array
    cost_of_state: Callable[[np.ndarray], bool] | None = None  # same, for one trusted (obs_dim,) array

    def state_cost(self, obs: np.ndarray) -> float:
        """Cost (0.0 / 1.0) of one observation straight from the simulator (no input checks)."""
        if self.cost_of_state is not None:
            return 1.0 if self.cost_of_state(obs) else 0.0
        return float(self.cost_of_next_obs(obs[None])[0])

    def __call__(self, next_obs: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """Cost of transitions landing in ``next_obs``: float array of 0.0 / 1.0.

        ``next_obs`` is one observation ``(obs_dim,)`` or a batch ``(..., obs_dim)``;
        the result has the batch shape. ``actions`` is accepted for a uniform
        ``c(s, a)`` signature and checked for shape, but no env's cost depends on
        it (all constraints here are on states).
        """
        obs = np.asarray(next_obs, dtype=np.float64)
        if obs.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"{self.env_id}: expected observations with last dimension {self.obs_dim}, "
                f"got shape {obs.shape}"
            )
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"{self.env_id}: observations contain NaN or inf")
        if actions is not None:
            acts = np.asarray(actions)
            if acts.shape[:-1] != obs.shape[:-1]:
                raise ValueError(
                    f"{self.env_id}: actions batch shape {acts.shape[:-1]} does not match "
                    f"observations batch shape {obs.shape[:-1]}"
                )
        batch_shape = obs.shape[:-1]
        flat = obs.reshape(-1, self.obs_dim)
        return self.cost_of_next_obs(flat).astype(np.float64).reshape(batch_shape)


def check_finite_action(env_id: str, action: np.ndarray) -> np.ndarray:
    """Return ``action`` as an array; raise ``ValueError`` naming the env if it holds NaN/inf.

    A NaN reaching MuJoCo produces a "simulation unstable" warning and garbage
    states; highway-env silently propagates it. Refusing it early keeps
    datasets and evaluations clean.
    """
    arr = np.asarray(action)
    if not all(map(math.isfinite, arr.ravel().tolist())):
        raise ValueError(f"{env_id}: action contains NaN or inf: {action!r}")
    return arr
