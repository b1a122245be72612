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
    crashed: bool = False  # ended in a collision (highway's info["crashed"]; False where undefined)

    @classmethod
    def from_arrays(
        cls, rewards: np.ndarray, costs: np.ndarray, success: bool = False, crashed: bool = False
    ) -> EpisodeMetrics:
        rewards, costs = np.asarray(rewards, dtype=np.float64), np.asarray(costs, dtype=np.float64)
        return cls(
            reward=float(rewards.sum()),
            cost=float(costs.sum()),
            feasible_reward=feasible_return(rewards, costs),
            length=int(rewards.size),
            violated=bool(np.any(costs > 0)),
            success=bool(success),
            crashed=bool(crashed),
        )

    def as_dict(self) -> dict:
        return asdict(self)


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for binary ``labels`` (ties count half).

    The probability that a random positive scores above a random negative
    (Mann-Whitney U); used for learned cost vs ground-truth cost labels.
    """
    scores = np.asarray(scores, dtype=np.float64).ravel()
    labels = np.asarray(labels).ravel().astype(bool)
    if scores.shape != labels.shape:
        raise ValueError(f"scores {scores.shape} and labels {labels.shape} differ in shape")
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError("AUC needs both positive and negative labels")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    # Average ranks over ties.
    boundaries = np.flatnonzero(np.diff(sorted_scores)) + 1
    starts = np.concatenate([[0], boundaries])
    ends = np.concatenate([boundaries, [len(scores)]])
    for s, e in zip(starts, ends):
        ranks[order[s:e]] = 0.5 * (s + e - 1) + 1
    u = ranks[labels].sum() - n_pos * (n_pos + 1) / 2
    return float(u / (n_pos * n_neg))
