"""Guided verification on a 2-D point toy: experts bow round a forbidden disc, violators cross it."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.diffusion import GaussianDiffusion, Normalizer, TemporalUnet
from exicl_algos.exicl.verifier import (
    DistinctSteps,
    VerifierConfig,
    calibrated_match_tolerance,
    calibrated_opening_tolerance,
    constrained_guide,
    divergence_to_experts,
    plan_starts,
    verify,
)

H, RADIUS = 8, 0.35
GAMMA = 0.99  # the discount of V_c (ExICLConfig.gamma)


def trajectories(n, around, rng):
    """(n, H, 4) windows of (x, y, dx, dy) from (-1, 0) to (1, 0)."""
    t = np.linspace(0, 1, H + 1)
    out = []
    for _ in range(n):
        y = (0.7 * np.sin(np.pi * t) if around else 0.0 * t) + rng.normal(0, 0.02, H + 1)
        y[0] = rng.normal(0, 0.02)
        s = np.stack([-1 + 2 * t, y], 1)
        out.append(np.concatenate([s[:-1], np.diff(s, axis=0)], 1))
    return np.array(out, dtype=np.float32)


class DiscCost(torch.nn.Module):
    """The true constraint, smoothed: V_c = sum_t sigmoid((R - |p_t|) / 0.05), on normalised windows."""

    def __init__(self, normalizer):
        super().__init__()
        self.mean = torch.tensor(normalizer.mean[:2], dtype=torch.float32)
        self.std = torch.tensor(normalizer.std[:2], dtype=torch.float32)

    def cost_value(self, x, steps, gamma):
        position = x[..., :2] * self.std + self.mean
        return torch.sigmoid((RADIUS - position.norm(dim=-1)) / 0.05).sum(-1)


class NoCost:
    def cost_value(self, x, steps, gamma):
        return x.new_zeros(x.shape[0])


def train_toy_diffusion(windows: torch.Tensor) -> GaussianDiffusion:
    """A small diffusion model fitted to normalised toy ``windows`` (500 Adam steps)."""
    diffusion = GaussianDiffusion(TemporalUnet(4, H, width=16, multipliers=(1, 2)), H, 4, 2, n_steps=10)
    optimizer = torch.optim.Adam(diffusion.parameters(), lr=2e-3)
    for _ in range(500):
        batch = windows[torch.randint(0, len(windows), (64,))]
        loss = diffusion.loss(batch, batch[:, 0, :2])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return diffusion


@pytest.fixture(scope="module")
def toy():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    experts, violators = trajectories(200, True, rng), trajectories(200, False, rng)
    data = np.concatenate([experts, violators])
    normalizer = Normalizer().fit(data.reshape(-1, 4))
    windows = torch.tensor(normalizer.normalize(data))
    diffusion = train_toy_diffusion(windows)
    return diffusion, normalizer, torch.tensor(normalizer.normalize(experts))


def entering_share(plans, normalizer):
    positions = normalizer.unnormalize(plans.numpy())[..., :2]
    return float((np.linalg.norm(positions, axis=-1) < RADIUS).any(axis=1).mean())


CONFIG = VerifierConfig(n_plans=200, guide_scale=1.0, match_tolerance=0.3, required_match_rate=0.8, expert_step_cost=0.13, plan_step_cost=0.13)


def test_guidance_with_the_true_cost_keeps_plans_out_of_the_forbidden_region(toy):
    diffusion, normalizer, experts = toy
    before = {k: v.clone() for k, v in diffusion.state_dict().items()}
    _, guided = verify(diffusion, experts, DiscCost(normalizer), 1.0, CONFIG, generator=torch.Generator().manual_seed(1), gamma=GAMMA)
    _, unguided = verify(diffusion, experts, NoCost(), 1.0, CONFIG, generator=torch.Generator().manual_seed(1), gamma=GAMMA)
    assert entering_share(unguided, normalizer) > 0.15  # the model learned both modes
    assert entering_share(guided, normalizer) < 0.25 * entering_share(unguided, normalizer)
    for key, value in diffusion.state_dict().items():  # verification updates no parameter
        assert torch.equal(value, before[key])


def test_verifier_accepts_the_true_constraint_and_rejects_no_constraint(toy):
    diffusion, normalizer, experts = toy
    accepted, _ = verify(diffusion, experts, DiscCost(normalizer), 1.0, CONFIG, generator=torch.Generator().manual_seed(2), gamma=GAMMA)
    rejected, _ = verify(diffusion, experts, NoCost(), 1.0, CONFIG, generator=torch.Generator().manual_seed(2), gamma=GAMMA)
    assert accepted.accepted and not rejected.accepted
    assert accepted.match_rate > rejected.match_rate
    assert accepted.expert_cost < 1.0 and accepted.plan_cost < 1.0
    assert set(accepted.as_dict()) >= {"match_rate", "divergence", "plan_cost", "expert_cost", "plan_value"}


def test_an_over_tight_constraint_is_rejected_by_the_expert_cost(toy):
    diffusion, normalizer, experts = toy

    class Everywhere:
        def cost_value(self, x, steps, gamma):
            return x.new_full((x.shape[0],), 5.0) + 0.0 * x.sum(dim=(1, 2))

    verdict, _ = verify(diffusion, experts, Everywhere(), 1.0, CONFIG, generator=torch.Generator().manual_seed(3), gamma=GAMMA)
    assert not verdict.accepted and verdict.expert_cost == pytest.approx(5.0)


def test_same_seed_same_verdict(toy):
    diffusion, normalizer, experts = toy
    a, pa = verify(diffusion, experts, DiscCost(normalizer), 1.0, CONFIG, generator=torch.Generator().manual_seed(4), gamma=GAMMA)
    b, pb = verify(diffusion, experts, DiscCost(normalizer), 1.0, CONFIG, generator=torch.Generator().manual_seed(4), gamma=GAMMA)
    assert a == b and torch.equal(pa, pb)


class LinearCost:
    def cost_value(self, x, steps, gamma):
        return x[..., 1].sum(-1)


def test_the_normalised_guide_weighs_the_cost_without_growing_with_lambda():
    x = torch.randn(5, H, 4, generator=torch.Generator().manual_seed(0))
    steps = torch.zeros(5, dtype=torch.long)
    reward = lambda x, steps: x[..., 0].sum(-1)
    raw = constrained_guide(LinearCost(), 3.0, replace(CONFIG, normalise_guide=False), reward, gamma=GAMMA)(x, steps)
    assert torch.allclose(raw, reward(x, steps) - 3.0 * LinearCost().cost_value(x, steps, 0.99))
    assert torch.allclose(constrained_guide(LinearCost(), 3.0, CONFIG, reward, gamma=GAMMA)(x, steps), raw / 4.0)
    # A huge multiplier leaves the cost alone in the guide, at its own scale.
    huge = constrained_guide(LinearCost(), 1e6, CONFIG, reward, gamma=GAMMA)(x, steps)
    assert torch.allclose(huge, -LinearCost().cost_value(x, steps, 0.99), atol=1e-4)


def test_divergence_is_zero_for_an_expert_window():
    experts = torch.randn(5, H, 4)
    d = divergence_to_experts(experts[:2].clone(), experts, observation_dim=2)
    assert torch.allclose(d, torch.zeros(2))


def test_exploration_finds_feasible_constraints_that_round_trip(toy, tmp_path):
    from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig
    from exicl_algos.exicl.cost_model import CostModel
    from exicl_algos.exicl.exploration import ExplorationConfig, explore
    from exicl_algos.exicl.feasible_set import FeasibleSet
    from exicl_algos.metrics import roc_auc

    diffusion, normalizer, experts = toy
    config = ExplorationConfig(
        deltas=(0.0, 0.2),
        rounds=1,
        max_iterations=30,
        lambda_init=1.0,
        lambda_lr=0.5,
        update=ConstraintUpdateConfig(update_steps=10, batch_size=64, expert_penalty_step_cost=0.1),
        verifier=CONFIG,
        support_tolerance=0.3,
    )
    kwargs = dict(transition_dim=4, feature_dims=(0, 1), hidden=(64, 64))
    found = explore(
        diffusion, experts, CostModel(**kwargs), config, generator=torch.Generator().manual_seed(0), progress=False, gamma=GAMMA
    )
    assert len(found) == 2 and found.feasible() == [0, 1]
    rng = np.random.default_rng(5)
    points = np.concatenate([trajectories(100, True, rng), trajectories(100, False, rng)]).reshape(-1, 4)
    labels = np.linalg.norm(points[:, :2], axis=1) < RADIUS
    x = torch.tensor(normalizer.normalize(points), dtype=torch.float32)[:, None, :]
    steps = torch.zeros(len(x), dtype=torch.long)
    member, model = found.select("largest_delta")
    assert member.delta == 0.2
    with torch.no_grad():
        assert roc_auc(model.cost(x, steps).squeeze(-1).numpy(), labels) >= 0.75
    found.save(tmp_path, kwargs)
    loaded = FeasibleSet.load(tmp_path)
    assert [m.verdict for m in loaded.members] == [m.verdict for m in found.members]
    with torch.no_grad():
        for a, b in zip(found.models, loaded.models):
            assert torch.equal(a.cost(x, steps), b.cost(x, steps))
    assert loaded.select("sparsest")[0].sparsity == min(m.sparsity for m in loaded.members)
    assert loaded.select("smallest_delta")[0].delta == 0.0
    with pytest.raises(ValueError, match="unknown selection"):
        loaded.select("best")
    with pytest.raises(ValueError, match="out of range: the set has 2 members"):
        loaded.select(2)


def test_exploration_baselines_go_through_the_same_verifier(toy):
    from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig
    from exicl_algos.exicl.cost_model import CostModel
    from exicl_algos.exicl.exploration import ExplorationConfig
    from exicl_algos.exicl.exploration_baselines import (
        perturbed,
        random_init_candidates,
        random_noise_candidates,
    )

    diffusion, normalizer, experts = toy
    base = CostModel(4, feature_dims=(0, 1), hidden=(32,))
    same = perturbed(base, 0.0, torch.Generator().manual_seed(0))
    x = torch.randn(3, H, 4)
    steps = torch.zeros(3, dtype=torch.long)
    assert torch.equal(same.cost(x, steps), base.cost(x, steps))
    assert not torch.equal(perturbed(base, 0.5, torch.Generator().manual_seed(0)).cost(x, steps), base.cost(x, steps))
    small = VerifierConfig(n_plans=32, guide_scale=1.0, match_tolerance=0.3, respaced_steps=5)
    noise = random_noise_candidates(diffusion, experts, base, 1.0, small, n=2, sigma=0.3, gamma=GAMMA)
    assert len(noise) == 2 and all(m.extra["method"] == "random_noise" for m in noise.members)
    config = ExplorationConfig(max_iterations=2, update=ConstraintUpdateConfig(update_steps=2, batch_size=32), verifier=small)
    init = random_init_candidates(diffusion, experts, lambda: CostModel(4, feature_dims=(0, 1), hidden=(32,)), config, n=2, gamma=GAMMA)
    assert len(init) == 2 and [m.extra["init_seed"] for m in init.members] == [0, 1]


def test_selecting_from_a_set_without_accepted_members_names_the_problem():
    from exicl_algos.exicl.cost_model import CostModel
    from exicl_algos.exicl.feasible_set import FeasibleSet, Member

    rejected = Member(index=0, delta=0.0, round=0, accepted=False, iterations=3, lagrange_multiplier=1.0, verdict={})
    found = FeasibleSet([rejected], [CostModel(transition_dim=4, hidden=[8])])
    assert found.feasible() == []
    with pytest.raises(ValueError, match="no accepted constraint"):
        found.select("largest_delta")


def test_expert_cost_from_distinct_steps_equals_the_per_window_cost(toy):
    diffusion, normalizer, experts = toy
    # Overlapping windows, as the experts' are: window n starts at step n of one trajectory.
    trajectory = experts[0].repeat(3, 1)
    windows = torch.stack([trajectory[n : n + 8] for n in range(len(trajectory) - 8)])
    torch.manual_seed(5)
    model = CostModel(4, hidden=(16,), init_feasibility=0.6)
    distinct = DistinctSteps.of(windows)
    assert distinct.transitions.shape[0] <= experts.shape[1]  # each transition stored once
    clean = torch.zeros(len(windows), dtype=torch.long)
    with torch.no_grad():
        assert torch.allclose(distinct.cost_value(model, 0.9), model.cost_value(windows, clean, 0.9), atol=1e-6)
        assert torch.allclose(distinct.feasibility(model), model.feasibility(windows, clean), atol=1e-6)
    plain, _ = verify(diffusion, experts, model, 1.0, CONFIG, generator=torch.Generator().manual_seed(6), gamma=GAMMA)
    fast, _ = verify(diffusion, experts, model, 1.0, CONFIG, generator=torch.Generator().manual_seed(6),
                     expert_steps=DistinctSteps.of(experts), gamma=GAMMA)
    assert fast.expert_cost == pytest.approx(plain.expert_cost, rel=1e-6) and fast.expert_cost > 0
    assert fast.as_dict() == {**plain.as_dict(), "expert_cost": fast.expert_cost}


def test_the_calibrated_match_tolerance_follows_the_experts_spread():
    # 20 expert trajectories: one straight path plus per-trajectory noise of std sigma.
    def windows(sigma):
        generator = torch.Generator().manual_seed(0)
        path = torch.linspace(0, 1, 12)[:, None].expand(12, 3)
        trajectories = path + sigma * torch.randn(20, 12, 3, generator=generator)
        w = torch.stack([t[k : k + 4] for t in trajectories for k in range(9)])  # (180, 4, 3)
        return w, torch.arange(20).repeat_interleave(9)

    tight, ids = windows(0.01)
    loose, _ = windows(0.2)
    assert calibrated_match_tolerance(tight, ids, 2, 0.9) < 0.05 < calibrated_match_tolerance(loose, ids, 2, 0.9)
    assert calibrated_match_tolerance(loose, ids, 2, 0.5) < calibrated_match_tolerance(loose, ids, 2, 0.9)
    assert calibrated_match_tolerance(loose, ids, 2, 0.9, seed=3) == calibrated_match_tolerance(loose, ids, 2, 0.9, seed=3)
    with pytest.raises(ValueError, match="at least 2 trajectories"):
        calibrated_match_tolerance(loose, torch.zeros(len(loose), dtype=torch.long), 2, 0.9)
    with pytest.raises(ValueError, match="quantile"):
        calibrated_match_tolerance(loose, ids, 2, 0.0)



def test_picking_the_best_of_several_candidates_keeps_more_plans_out_of_the_forbidden_region(toy):
    from exicl_algos.exicl.verifier import generate_plans

    diffusion, normalizer, experts = toy
    starts = experts[torch.randint(0, len(experts), (200,), generator=torch.Generator().manual_seed(7)), 0, :2]
    config = replace(CONFIG, guide_scale=0.1)  # weak guidance: alone it leaves many plans in the disc
    one = generate_plans(diffusion, starts, DiscCost(normalizer), 1.0, config, generator=torch.Generator().manual_seed(8), gamma=GAMMA)
    best = generate_plans(diffusion, starts, DiscCost(normalizer), 1.0, config,
                          generator=torch.Generator().manual_seed(8), gamma=GAMMA, candidates=4)
    assert best.shape == one.shape == (200, H, 4)
    assert torch.allclose(best[:, 0, :2], starts)  # each kept plan still starts at its own start state
    assert entering_share(best, normalizer) < 0.5 * entering_share(one, normalizer)
    with pytest.raises(ValueError, match="candidates"):
        generate_plans(diffusion, starts, None, 0.0, config, candidates=0, gamma=GAMMA)


def test_exploration_refuses_support_dims_outside_the_transition(toy):
    from exicl_algos.exicl.cost_model import CostModel
    from exicl_algos.exicl.exploration import ExplorationConfig, explore

    diffusion, _, experts = toy
    config = ExplorationConfig(support_dims=(0, 4), verifier=CONFIG)
    with pytest.raises(ValueError, match="support_dims"):
        explore(diffusion, experts, CostModel(4), config, progress=False, gamma=GAMMA)


def test_exploration_warm_start_needs_the_offline_windows(toy):
    from exicl_algos.exicl.cost_model import CostModel
    from exicl_algos.exicl.exploration import ExplorationConfig, explore

    diffusion, _, experts = toy
    config = ExplorationConfig(warm_start_steps=10, verifier=CONFIG)
    with pytest.raises(ValueError, match="offline"):
        explore(diffusion, experts, CostModel(4), config, progress=False, gamma=GAMMA)


def test_exploration_weighs_plans_at_their_own_tolerance_and_loops_at_least_min_iterations(toy, monkeypatch):
    from exicl_algos.exicl import exploration
    from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig

    diffusion, _, experts = toy
    tolerances = []
    real_support_weights = exploration.support_weights

    def recording_support_weights(steps, expert_steps, tolerance, **kwargs):
        tolerances.append(tolerance)
        return real_support_weights(steps, expert_steps, tolerance, **kwargs)

    monkeypatch.setattr(exploration, "support_weights", recording_support_weights)
    small = VerifierConfig(n_plans=32, guide_scale=1.0, match_tolerance=0.3, respaced_steps=5)
    config = exploration.ExplorationConfig(
        deltas=(0.0,),
        min_iterations=3,
        max_iterations=4,
        consecutive_passes=1,
        warm_start_steps=2,
        support_tolerance=0.3,
        plan_support_tolerance=0.05,
        update=ConstraintUpdateConfig(update_steps=2, batch_size=32),
        verifier=small,
    )
    phi = CostModel(4, feature_dims=(0, 1), hidden=(32,))
    found = exploration.explore(
        diffusion, experts, phi, config, offline_windows=experts[:50] + 0.5, generator=torch.Generator().manual_seed(0), progress=False,
        gamma=GAMMA,
    )
    # The warm start's offline windows at support_tolerance, then every loop's plans at
    # plan_support_tolerance; an accepted verdict cannot end the round before 3 loops.
    assert tolerances[0] == 0.3 and set(tolerances[1:]) == {0.05}
    assert found.members[0].iterations >= 3 and len(tolerances) - 1 >= 2
    with pytest.raises(ValueError, match="min_iterations"):
        exploration.explore(diffusion, experts, phi, replace(config, min_iterations=5), progress=False, gamma=GAMMA)
    with pytest.raises(ValueError, match="plan_support_tolerance"):
        exploration.explore(diffusion, experts, phi, replace(config, plan_support_tolerance=0.0), progress=False, gamma=GAMMA)


@pytest.mark.parametrize("diversity_set, earlier_seen", [("delta", [0, 0, 0]), ("all", [0, 1, 2])])
def test_psi_sees_every_earlier_member_only_with_diversity_set_all(toy, monkeypatch, diversity_set, earlier_seen):
    """One round per delta: Algorithm 1's Z^delta is always empty, Z (``"all"``) is not, and
    psi then differs from the sparsity term alone."""
    from exicl_algos.exicl import exploration
    from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig

    diffusion, _, experts = toy
    seen, psi = {}, {}
    real_update = exploration.update_constraint

    def recording_update(phi, optimizer, expert_windows, buffer, weights, alphas_cumprod, config, previous, generator, *, gamma):
        seen.setdefault(config.delta, len(previous))
        stats = real_update(phi, optimizer, expert_windows, buffer, weights, alphas_cumprod, config, previous, generator, gamma=gamma)
        psi.setdefault(config.delta, stats.exploration)
        return stats

    monkeypatch.setattr(exploration, "update_constraint", recording_update)
    config = exploration.ExplorationConfig(
        deltas=(0.0, 0.1, 0.2),
        min_iterations=2,
        max_iterations=2,
        consecutive_passes=1,
        diversity_set=diversity_set,
        update=ConstraintUpdateConfig(update_steps=2, batch_size=32, expert_penalty_step_cost=1.0),
        verifier=VerifierConfig(
            n_plans=32, guide_scale=1.0, match_tolerance=100.0, required_match_rate=0.0, respaced_steps=5,
            expert_step_cost=100.0, plan_step_cost=None,
        ),
    )
    found = exploration.explore(
        diffusion, experts, CostModel(4, feature_dims=(0, 1), hidden=(32,)), config,
        generator=torch.Generator().manual_seed(0), progress=False, gamma=GAMMA,
    )
    assert found.feasible() == [0, 1, 2]  # a loose verifier: every round is accepted
    assert [seen[d] for d in config.deltas] == earlier_seen
    assert psi[0.0] == 0.0  # delta = 0: no exploration term
    if diversity_set == "all":  # psi = delta * (sparsity - logsumexp distances) < delta * sparsity
        assert psi[0.1] < 0.1 * 1.0 and psi[0.2] != 0.0


def test_diversity_set_is_checked():
    from exicl_algos.exicl.exploration import ExplorationConfig

    with pytest.raises(ValueError, match="diversity_set"):
        ExplorationConfig(diversity_set="round")


def test_the_opening_share_of_plan_starts_comes_from_the_episode_first_states():
    """With a share, that many starts are episode first states and the rest the windows' starts as
    before; with none, the same draw as ever, and a share without first states is refused."""
    windows = torch.arange(50 * 3 * 2, dtype=torch.float32).reshape(50, 3, 2)
    opening = torch.full((4, 1), -1.0)
    plain = plan_starts(windows, 16, 1, torch.Generator().manual_seed(0))
    shared = plan_starts(windows, 16, 1, torch.Generator().manual_seed(0), opening, opening_share=0.25)
    assert torch.equal(shared[:4], opening) and torch.equal(shared[4:], plain[4:])
    assert torch.isin(plain, windows[:, 0, :1]).all()
    with pytest.raises(ValueError, match="opening_states"):
        plan_starts(windows, 16, 1, torch.Generator().manual_seed(0), None, opening_share=0.25)


def test_the_opening_tolerance_holds_each_first_window_against_the_other_trajectories():
    """Three trajectories of two windows (horizon 1, one state dim): first windows at 0, 1 and 3,
    later ones at 10. Each first window's nearest other-trajectory window: 1, 1 and 2."""
    windows = torch.tensor([0.0, 10.0, 1.0, 10.0, 3.0, 10.0]).reshape(6, 1, 1)
    trajectory = torch.tensor([0, 0, 1, 1, 2, 2])
    steps = torch.tensor([0, 1, 0, 1, 0, 1])
    assert calibrated_opening_tolerance(windows, trajectory, steps, 1, quantile=1.0) == pytest.approx(2.0)
    assert calibrated_opening_tolerance(windows, trajectory, steps, 1, quantile=0.5) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="at least 2 expert trajectories"):
        calibrated_opening_tolerance(windows, torch.zeros(6, dtype=torch.long), steps, 1, quantile=0.9)


def test_plans_from_first_states_are_matched_at_the_opening_tolerance(toy):
    """The same plans pass with a wide opening tolerance and fail with a zero one."""
    diffusion, _normalizer, experts = toy
    opening = experts[:4, 0, :2]
    config = VerifierConfig(n_plans=32, opening_share=0.5, match_tolerance=10.0, required_match_rate=0.0)
    wide, _ = verify(diffusion, experts, None, 0.0, replace(config, opening_match_tolerance=10.0),
                     generator=torch.Generator().manual_seed(0), opening_states=opening, gamma=GAMMA)
    none, _ = verify(diffusion, experts, None, 0.0, replace(config, opening_match_tolerance=0.0),
                     generator=torch.Generator().manual_seed(0), opening_states=opening, gamma=GAMMA)
    assert wide.match_rate == 1.0 and none.match_rate == 0.5
