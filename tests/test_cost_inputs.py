import numpy as np
import pytest

from exicl_algos.exicl.cost_inputs import separating_dims


def toy(n=400, seed=0):
    """Dim 0 is noise; dim 1 is higher for experts, dim 2 lower (each separates them perfectly)."""
    rng = np.random.default_rng(seed)
    is_expert = np.arange(n) < n // 2
    x = rng.normal(size=(n, 3))
    x[:, 1] = np.where(is_expert, 2.0, -2.0) + 0.1 * rng.normal(size=n)
    x[:, 2] = -x[:, 1]
    return x, is_expert


def test_the_dims_that_tell_experts_apart_either_way_are_chosen():
    x, is_expert = toy()
    assert separating_dims(x, is_expert, [0, 1, 2], min_auc=0.9) == (1, 2)
    assert separating_dims(x, is_expert, [0, 2], min_auc=0.9) == (2,)


def test_with_no_dim_above_the_threshold_the_best_one_is_kept():
    x, is_expert = toy()
    assert separating_dims(x, is_expert, [0, 1], min_auc=1.0) in {(0,), (1,)}
    x[:, 1] = np.where(is_expert, 0.6, -0.6) + np.random.default_rng(1).normal(size=len(x))  # overlapping now
    assert separating_dims(x, is_expert, [0, 1], min_auc=0.99) == (1,)


def test_bad_input_is_refused_in_one_line():
    x, is_expert = toy()
    with pytest.raises(ValueError, match="min_auc"):
        separating_dims(x, is_expert, [0], min_auc=0.2)
    with pytest.raises(ValueError, match="both expert and non-expert"):
        separating_dims(x, np.ones(len(x), dtype=bool), [0], min_auc=0.9)
    with pytest.raises(ValueError, match="no candidate"):
        separating_dims(x, is_expert, [], min_auc=0.9)
