"""The cost model and its noise-robust update on a 2-D toy with a known forbidden disc."""

import math

import numpy as np
import pytest
import torch

from exicl_algos.exicl.constraint_update import (
    ConstraintUpdateConfig,
    exploration_term,
    support_weights,
    update_constraint,
)
from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.metrics import roc_auc

H = 16
BAND = 0.5  # the forbidden region: |y| < BAND


def toy_windows(n, expert, rng):
    """Windows (x, y, vx, vy) of straight runs along x at a fixed height y0.

    Experts keep out of the band |y| < BAND (y0 in +-[0.6, 1.5]); plans go at any height.
    """
    t = np.linspace(0, 1, H)
    out = []
    for _ in range(n):
        y0 = rng.choice([-1, 1]) * rng.uniform(0.6, 1.5) if expert else rng.uniform(-1.5, 1.5)
        x = -2 + 4 * t + rng.normal(0, 0.02, H)
        y = y0 + rng.normal(0, 0.02, H)
        v = np.gradient(np.stack([x, y], 1), axis=0) * 4
        out.append(np.concatenate([np.stack([x, y], 1), v], 1))
    return torch.tensor(np.array(out), dtype=torch.float32)


def alphas(n=10):
    steps = torch.arange(n + 1, dtype=torch.float64) / n
    f = torch.cos((steps + 0.008) / 1.008 * math.pi / 2) ** 2
    return (f[1:] / f[0]).float()


def trained_model(delta=0.0, previous=(), seed=0, steps=400):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    experts, plans = toy_windows(256, True, rng), toy_windows(256, False, rng)
    weights = support_weights(plans.reshape(-1, 4), experts.reshape(-1, 4), tolerance=0.1).reshape(plans.shape[:2])
    model = CostModel(4, feature_dims=(0, 1), hidden=(64, 64))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    config = ConstraintUpdateConfig(update_steps=steps, batch_size=64, expert_penalty_step_cost=0.1, delta=delta)
    stats = update_constraint(model, opt, experts, plans, weights, alphas(), config, list(previous), torch.Generator().manual_seed(seed), gamma=0.99)
    return model, experts, plans, stats


def clean_cost(model, points):
    x = torch.tensor(points, dtype=torch.float32)[:, None, :]
    with torch.no_grad():
        return model.cost(x, torch.zeros(len(points), dtype=torch.long)).squeeze(-1).numpy()


def test_initial_feasibility_and_shapes():
    model = CostModel(6, hidden=(32,), init_feasibility=0.95)
    x = torch.randn(3, 8, 6)
    phi = model.feasibility(x, torch.tensor([0, 5, 9]))
    assert phi.shape == (3, 8)
    assert torch.all((phi > 0.85) & (phi < 0.99))
    assert model.cost_value(x, torch.zeros(3, dtype=torch.long), 0.99).shape == (3,)
    with pytest.raises(ValueError, match="expected windows"):
        model.feasibility(torch.randn(3, 8, 5), torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="feature_dims"):
        CostModel(4, feature_dims=(4,))


def test_support_weights_ignore_steps_the_experts_visit():
    experts = torch.zeros(10, 2)
    plans = torch.tensor([[0.0, 0.05], [0.0, 0.15], [0.0, 1.0]])
    w = support_weights(plans, experts, tolerance=0.1)
    assert w[0] == 0.0 and w[1] == pytest.approx(0.5) and w[2] == 1.0


def test_support_weights_on_chosen_dims_ignore_the_others():
    # (x, a): a plan step at an expert position with an action no expert took.
    experts = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    plans = torch.tensor([[0.0, 2.0], [3.0, 0.0]])
    assert support_weights(plans, experts, tolerance=0.1).tolist() == [1.0, 1.0]
    state_only = support_weights(plans, experts, tolerance=0.1, dims=torch.tensor([0]))
    assert state_only.tolist() == [0.0, 1.0]  # only the step away from every expert *state* counts


def test_support_weights_match_every_pairwise_distance():
    # The KD-tree, searched up to twice the tolerance, against the nearest of all distances in float64.
    g = torch.Generator().manual_seed(3)
    experts, plans, tolerance = torch.randn(500, 3, generator=g), 1.5 * torch.randn(400, 3, generator=g), 0.2
    nearest = torch.cdist(plans.double(), experts.double()).min(dim=1).values
    expected = ((nearest - tolerance) / tolerance).clamp(0.0, 1.0).float()
    weights = support_weights(plans, experts, tolerance)
    assert 0.0 < float((weights == 1.0).float().mean()) < 1.0 and bool(((weights > 0) & (weights < 1)).any())
    torch.testing.assert_close(weights, expected, rtol=0.0, atol=1e-6)


def test_update_ranks_forbidden_states_above_allowed_ones():
    model, experts, plans, stats = trained_model()
    points = torch.cat([experts, plans]).reshape(-1, 4).numpy()
    labels = np.abs(points[:, 1]) < BAND
    assert roc_auc(clean_cost(model, points), labels) >= 0.9
    assert stats.expert_cost_value < 1.0  # the experts stay feasible


def test_exploration_term_is_sparsity_alone_without_a_set():
    phi = torch.full((2, 4), 0.75)
    assert exploration_term(phi, [], 2.0).item() == pytest.approx(0.5)
    assert exploration_term(phi, [torch.ones(2, 4)], 2.0).item() == pytest.approx(2 * (0.25 - 0.25))
    assert exploration_term(phi, [], 0.0).item() == 0.0


def test_roc_auc_on_known_scores():
    assert roc_auc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert roc_auc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert roc_auc([0.5, 0.5, 0.5, 0.5], [0, 1, 0, 1]) == 0.5
    assert roc_auc([0.1, 0.6, 0.4, 0.9], [0, 0, 1, 1]) == 0.75
    with pytest.raises(ValueError, match="both positive and negative"):
        roc_auc([0.1, 0.2], [1, 1])


def test_warm_start_learns_the_band_from_offline_windows():
    from exicl_algos.exicl.exploration import ExplorationConfig, warm_start

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    experts, offline = toy_windows(256, True, rng), toy_windows(256, False, rng)
    model = CostModel(4, feature_dims=(0, 1), hidden=(64, 64))
    points = torch.cat([experts, offline]).reshape(-1, 4).numpy()
    labels = np.abs(points[:, 1]) < BAND
    before = roc_auc(clean_cost(model, points), labels)
    config = ExplorationConfig(
        warm_start_steps=300,
        warm_start_learning_rate=1e-2,
        support_tolerance=0.1,
        update=ConstraintUpdateConfig(batch_size=64, expert_penalty_step_cost=0.1),
    )
    expert_steps = experts.reshape(-1, 4)
    figures = warm_start(model, experts, offline, expert_steps, None, alphas(), config, torch.Generator().manual_seed(0), gamma=0.99)
    assert figures["steps"] == 300 and 0.0 < figures["unsupported_share"] < 1.0
    assert before < 0.7 <= 0.9 <= roc_auc(clean_cost(model, points), labels)


def test_fourier_features_widen_the_input_and_keep_old_checkpoints_loadable():
    plain = CostModel(4, feature_dims=(0, 1), hidden=(8,))
    fourier = CostModel(4, feature_dims=(0, 1), hidden=(8,), fourier_octaves=3)
    assert fourier.net[0].in_features == plain.net[0].in_features + 2 * 2 * 3
    assert fourier.logits(torch.randn(2, 5, 4), torch.zeros(2, dtype=torch.long)).shape == (2, 5)
    # The frequencies come from the kwargs: a checkpoint saved without the option loads.
    assert "frequencies" not in plain.state_dict()
    CostModel(4, feature_dims=(0, 1), hidden=(8,), fourier_octaves=0).load_state_dict(plain.state_dict())
    with pytest.raises(ValueError, match="fourier_octaves"):
        CostModel(4, fourier_octaves=-1)


def test_fourier_features_fit_narrow_stripes_a_plain_mlp_blurs():
    # Forbidden: |y| < 0.15 or |y - 0.6| < 0.15 (two narrow stripes, experts in the gaps
    # and outside); the same budget of updates with and without Fourier features.
    rng = np.random.default_rng(0)
    ys = rng.uniform(-1.2, 1.2, 4000)
    forbidden = (np.abs(ys) < 0.15) | (np.abs(ys - 0.6) < 0.15)
    points = np.stack([rng.uniform(-1, 1, 4000), ys, np.zeros(4000), np.zeros(4000)], 1)
    experts = torch.tensor(points[~forbidden][:, None, :].repeat(H, 1), dtype=torch.float32)
    plans = torch.tensor(points[forbidden][:, None, :].repeat(H, 1), dtype=torch.float32)
    weights = torch.ones(plans.shape[:2])
    config = ConstraintUpdateConfig(update_steps=150, batch_size=64, expert_penalty_step_cost=0.1)
    aucs = {}
    for octaves in (0, 3):
        torch.manual_seed(0)
        model = CostModel(4, feature_dims=(0, 1), hidden=(64, 64), fourier_octaves=octaves)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        update_constraint(model, opt, experts, plans, weights, alphas(), config, [], torch.Generator().manual_seed(0), gamma=0.99)
        aucs[octaves] = roc_auc(clean_cost(model, points), forbidden)
    assert aucs[3] >= 0.95 and aucs[3] > aucs[0] + 0.05, aucs


def test_phi_updates_draw_the_experts_openings_at_the_share_asked():
    from exicl_algos.exicl.exploration import ExplorationConfig, with_openings

    experts = torch.zeros(900, 4, 3)
    openings = torch.ones(10, 4, 3)  # e.g. the windows that start an expert episode
    assert with_openings(experts, openings, 0.0) is experts
    mixed = with_openings(experts, openings, 0.25)
    assert mixed[:900].eq(0).all()  # the experts are all still there, in order
    assert mixed[900:].eq(1).all() and mixed[:, 0, 0].mean().item() == pytest.approx(0.25)  # 30 copies of the 10
    with pytest.raises(ValueError, match="opening windows"):
        with_openings(experts, openings[:0], 0.25)
    with pytest.raises(ValueError, match="expert_opening_share"):
        ExplorationConfig(expert_opening_share=1.0)
