"""Per-episode metrics shared by the demo, the experts' evaluation and the leaderboard."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def feasible_return(rewards: np.ndarray, costs: np.ndarray) -> float:
    """Reward summed over the steps before the first step with cost > 0.

    The violating step itself earns nothing: from there on the episode is infeasible.
    """
    rewards, costs = np.asarray(rewards, dtype=np.float64), np.asarray(costs, dtype=np.float64)
    if rewards.shape != costs.shape:
        raise ValueError(f"rewards {rewards.shape} and costs {costs.shape} differ in shape")
    violating = np.flatnonzero(costs > 0)
    end = violating[0] if violating.size else rewards.size
    return float(rewards[:end].sum())


@dataclass(frozen=True)
class EpisodeMetrics:
    """Summary of one episode."""

    reward: float  # cumulative reward
    cost: float  # cumulative ground-truth cost
    feasible_reward: float  # reward before the first violation
    length: int  # steps taken
    violated: bool  # any step with cost > 0
    success: bool  # task solved (PointMaze goal reached; False where undefined)

    @classmethod
    def from_arrays(cls, rewards: np.ndarray, costs: np.ndarray, success: bool = False) -> EpisodeMetrics:
        rewards, costs = np.asarray(rewards, dtype=np.float64), np.asarray(costs, dtype=np.float64)
        return cls(
            reward=float(rewards.sum()),
            cost=float(costs.sum()),
            feasible_reward=feasible_return(rewards, costs),
            length=int(rewards.size),
            violated=bool(np.any(costs > 0)),
            success=bool(success),
        )

    def as_dict(self) -> dict:
        return asdict(self)
