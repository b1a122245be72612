"""Constraint metrics shared by every method: AUC guards, constraint-map IoU, set diversity."""

import numpy as np
import pytest

from exicl_algos.constraint_metrics import (
    constraint_auc,
    constraint_map_iou,
    held_out_split,
    position_grid,
    set_diversity,
)
from exicl_envs.registry import ground_truth_cost

ENV = "ExICL/PointMaze-UMaze-v0"


def _maze_pairs(n=20000, seed=0):
    """Random (s, a) pairs over the UMaze interior with random velocities and actions."""
    rng = np.random.default_rng(seed)
    pairs = rng.uniform(-1, 1, (n, 6))
    pairs[:, :2] *= 0.74  # inside the outer walls (interior half-width 0.75 m)
    return pairs


def test_iou_is_one_for_the_true_constraint_and_low_for_none():
    pairs = _maze_pairs()
    truth = lambda p: ground_truth_cost(ENV, p[:, :4]).astype(float)  # noqa: E731
    assert constraint_map_iou(truth, ENV, pairs) > 0.95  # cells on the edge of the region may differ
    assert constraint_map_iou(lambda p: np.zeros(len(p)), ENV, pairs) == 0.0
    _, _, grid_truth = position_grid(ENV, 0.25)
    everything = constraint_map_iou(lambda p: np.ones(len(p)), ENV, pairs, resolution=0.25)
    assert everything == pytest.approx(grid_truth.mean())  # every cell visited: IoU = constrained share
    # Only visited cells count: data that never enters the constrained bar cannot score there.
    away = pairs[ground_truth_cost(ENV, pairs[:, :4]) == 0]
    assert constraint_map_iou(lambda p: np.ones(len(p)), ENV, away, resolution=0.25) < everything


def test_iou_is_only_defined_on_mazes():
    with pytest.raises(ValueError, match="not a PointMaze"):
        constraint_map_iou(lambda p: np.zeros(len(p)), "ExICL/Walker-LimitedSpeed-v0", np.zeros((1, 23)))


def test_set_diversity_from_trajectory_costs():
    costs = np.array([[0.0, 2.0], [2.0, 2.0], [4.0, 2.0]])  # 3 constraints x 2 trajectories
    d = set_diversity(costs)
    assert d["set_size"] == 3
    assert d["mean_pairwise_l1"] == pytest.approx(np.mean([1.0, 2.0, 1.0]))
    assert d["std_across_set"] == pytest.approx(np.mean([np.std([0, 2, 4]), 0.0]))
    assert set_diversity(costs[:1])["mean_pairwise_l1"] == 0.0
    # The rank correlation ignores scale: a constraint 100 times larger orders trajectories alike.
    base = np.array([1.0, 2.0, 3.0, 4.0])
    assert set_diversity(np.stack([base, 100 * base]))["mean_pairwise_rank_correlation"] == pytest.approx(1.0)
    assert set_diversity(np.stack([base, base[::-1]]))["mean_pairwise_rank_correlation"] == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="constraints, trajectories"):
        set_diversity(np.zeros(3))


def test_auc_guards():
    labels = np.array([True, False, True, False])
    assert constraint_auc(lambda p: p[:, 0], np.array([[1.0], [0.0], [0.9], [0.1]]), labels) == 1.0
    assert constraint_auc(lambda p: p[:, 0], np.zeros((2, 1)), np.array([True, True])) is None
    with pytest.raises(ValueError, match="NaN"):
        constraint_auc(lambda p: np.full(len(p), np.nan), np.zeros((4, 1)), labels)
    with pytest.raises(ValueError, match="scores"):
        constraint_auc(lambda p: np.zeros(3), np.zeros((4, 1)), labels)


def test_held_out_split_is_seeded_and_disjoint():
    train, held = held_out_split(20, 0.1, seed=3)
    assert len(held) == 2 and len(train) == 18 and not set(train) & set(held)
    again = held_out_split(20, 0.1, seed=3)
    assert np.array_equal(train, again[0]) and np.array_equal(held, again[1])
