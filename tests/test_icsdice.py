"""ICSDICE baseline: the conjugate, the residual and mask, the cost it learns on a toy
problem with a known answer, config, resume, and input checks. No real datasets."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

import baselines.icsdice as icsdice
from exicl_algos.checkpoints import load_checkpoint
from exicl_algos.data import OfflineData, Trajectory
from exicl_algos.metrics import roc_auc

ENV = "ExICL/PointMaze-UMaze-v0"  # only its action box [-1, 1]^2 and obs size 4 are used
START, GOAL = np.array([0.0, 0.0]), np.array([1.0, 0.0])
DETOUR = [np.array(p) for p in ((0.25, 0.0), (0.5, 0.5), (0.75, 0.0))]  # the expert's way round the box
STEP = 0.08


def forbidden(xy: np.ndarray) -> np.ndarray:
    """The toy's hidden constraint: a box across the straight start -> goal line."""
    return (np.abs(xy[..., 0] - 0.5) < 0.15) & (np.abs(xy[..., 1]) < 0.15)


def _trajectory(points: np.ndarray, source: str, reached: bool) -> Trajectory:
    vel = np.diff(points, axis=0, prepend=points[:1])
    obs = np.concatenate([points, vel], 1)
    actions = np.clip(np.diff(points, axis=0) / STEP, -1, 1)
    rewards = np.zeros(len(actions))
    terminations = np.zeros(len(actions), bool)
    if reached:
        rewards[-1], terminations[-1] = 1.0, True
    truncations = ~terminations & (np.arange(len(actions)) == len(actions) - 1)
    return Trajectory(obs, actions, rewards, terminations, truncations, source)


def _path(rng: np.random.Generator, via: list[np.ndarray]) -> np.ndarray:
    """Straight segments through ``via`` at speed STEP, with small noise."""
    points = [START + rng.uniform(-0.03, 0.03, 2)]
    for target in via:
        while np.linalg.norm(target - points[-1]) > STEP:
            direction = (target - points[-1]) / np.linalg.norm(target - points[-1])
            points.append(points[-1] + STEP * direction + rng.normal(0, 0.01, 2))
    points.append(GOAL.copy())
    return np.array(points)


def toy_data(seed: int = 0, n: int = 40) -> OfflineData:
    """Experts follow the start -> goal line but detour around the box (~21 steps);
    violating trajectories cut straight through it (~13 steps, so more discounted
    reward). Off the box the violating path runs where the expert runs, so only the
    box is left to explain the expert's detour. (No random walks: ICSDICE also raises
    the cost of non-expert data the expert never visits when the value marks it
    superior, which is the method's ambiguity, not the answer this toy checks.)"""
    rng = np.random.default_rng(seed)
    expert = [_trajectory(_path(rng, [p + rng.normal(0, 0.03, 2) for p in DETOUR] + [GOAL]), "expert", True)
              for _ in range(n)]
    violating = [_trajectory(_path(rng, [GOAL]), "violating", True) for _ in range(n)]
    return OfflineData(ENV, expert, violating)


def toy_config(**kwargs) -> icsdice.ICSDICEConfig:
    base = dict(env_id=ENV, steps=1_500, value_warmup=500, batch_size=128, hidden=(64, 64), gamma=0.95,
                value_lr=1e-3, cost_lr=1e-3, policy_lr=1e-3, checkpoint_every=500)
    return icsdice.ICSDICEConfig(**{**base, **kwargs})


@pytest.fixture
def toy(monkeypatch):
    data = toy_data()
    monkeypatch.setattr(icsdice, "load_offline_data", lambda env_id: data)
    return data


def _labelled(data: OfflineData) -> tuple[np.ndarray, np.ndarray]:
    trajs = data.all
    pairs = np.concatenate([np.concatenate([t.observations[:-1], t.actions], 1) for t in trajs])
    labels = np.concatenate([forbidden(t.observations[1:, :2]) for t in trajs])
    return pairs, labels


# ---- the conjugate ---------------------------------------------------------------------

def test_f_star_values_and_derivative():
    y = torch.tensor([-5.0, -2.0, -1.0, 0.0, 2.0])
    assert torch.allclose(icsdice.f_star(y), torch.tensor([0.0, 0.0, -0.75, 0.0, 3.0]))
    assert torch.allclose(icsdice.f_star_prime(y), torch.tensor([0.0, 0.0, 0.5, 1.0, 2.0]))
    # f*' is the derivative of f* away from the kink at -2.
    x = torch.tensor([-4.0, -2.5, -1.5, -0.3, 0.7, 3.0], requires_grad=True)
    (grad,) = torch.autograd.grad(icsdice.f_star(x).sum(), x)
    assert torch.allclose(grad, icsdice.f_star_prime(x.detach()))


def _learner(value: float, cost_logit: float, alpha: float = 1e-4) -> icsdice.ICSDICE:
    config = toy_config(alpha=alpha)
    learner = icsdice.ICSDICE(config, 4, 2, -np.ones(2), np.ones(2))
    with torch.no_grad():  # constant value nu = value, constant cost sigmoid(cost_logit)
        for net in (learner.value, learner.cost.net):
            for p in net.parameters():
                p.zero_()
        learner.value[-1].bias.fill_(value)
        learner.cost.net[-1].bias.fill_(cost_logit)
    return learner


def _batch(rewards, terminals) -> icsdice.Transitions:
    n = len(rewards)
    return icsdice.Transitions(torch.zeros(n, 4), torch.zeros(n, 4), torch.zeros(n, 2),
                               torch.tensor(rewards, dtype=torch.float32), torch.tensor(terminals, dtype=torch.float32))


def test_residual_mask_and_superior_weights():
    gamma, alpha = 0.95, 1e-4
    batch = _batch([0.0, 1.0, 0.0, 1.0], [0, 0, 1, 1])
    feasible = _learner(value=0.5, cost_logit=-5.0, alpha=alpha)  # c ~ 0.007 < limit: bootstrap
    mask = feasible.feasible_mask(batch)
    assert mask.tolist() == [1, 1, 1, 1]
    delta = feasible.residual(batch, mask).detach()
    expected = torch.tensor([(gamma - 1) * 0.5, 1 + (gamma - 1) * 0.5, -0.5, 0.5])
    assert torch.allclose(delta, expected, atol=1e-6)
    w = icsdice.f_star_prime(delta / alpha)
    assert w.tolist()[0] == 0.0 and w.tolist()[2] == 0.0  # low residual: not superior
    assert (w[[1, 3]] > 0).all()
    # A cost above the limit removes the bootstrap: the residual becomes r - nu(s).
    blocked = _learner(value=0.5, cost_logit=5.0, alpha=alpha)
    mask = blocked.feasible_mask(batch)
    assert mask.tolist() == [0, 0, 0, 0]
    assert torch.allclose(blocked.residual(batch, mask).detach(), torch.tensor([-0.5, 0.5, -0.5, 0.5]), atol=1e-6)
    # Just below -2 alpha the weight is zero, just above it is positive.
    assert icsdice.f_star_prime(torch.tensor([-2.1 * alpha]) / alpha).item() == 0.0
    assert icsdice.f_star_prime(torch.tensor([-1.9 * alpha]) / alpha).item() > 0.0


# ---- the learned cost on a toy with a known answer ------------------------------------------

def test_toy_cost_ranks_the_forbidden_box_first(toy, tmp_path):
    torch.set_num_threads(1)
    learner = icsdice.train_icsdice(toy_config(), tmp_path / "run", progress=False)
    normalizer = icsdice.load_normalizer(tmp_path / "run" / "obs_normalizer.json")
    pairs, labels = _labelled(toy)
    cost = icsdice.pair_cost(learner.cost, normalizer)(pairs)
    assert cost.shape == labels.shape and np.all((cost > 0) & (cost < 1))
    assert roc_auc(cost, labels) >= 0.9
    assert cost[labels].mean() > 0.8  # the box itself is charged
    expert_pairs = np.concatenate([np.concatenate([t.observations[:-1], t.actions], 1) for t in toy.expert])
    assert icsdice.pair_cost(learner.cost, normalizer)(expert_pairs).mean() < 0.2
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["method"] == "icsdice" and run["env_id"] == ENV


def test_untrained_cost_does_not_rank_the_box(toy):
    """The AUC check above can fail: an untrained cost is near constant and ranks at chance."""
    learner = icsdice.ICSDICE(toy_config(), 4, 2, -np.ones(2), np.ones(2))
    normalizer = icsdice.Normalizer().fit(np.concatenate([t.observations for t in toy.all]))
    pairs, labels = _labelled(toy)
    assert roc_auc(icsdice.pair_cost(learner.cost, normalizer)(pairs), labels) < 0.9


# ---- config, resume, input checks ---------------------------------------------------------

def test_config_round_trip_and_profiles():
    config = icsdice.ICSDICEConfig.for_profile(ENV, "paper", seed=3)
    assert icsdice.ICSDICEConfig.from_dict(json.loads(json.dumps(asdict(config)))) == config
    quick = icsdice.ICSDICEConfig.for_profile(ENV, "quick")
    assert quick.steps < config.steps and quick.value_warmup < quick.steps
    assert (quick.alpha, quick.expert_fraction, quick.cost_l2, quick.cost_limit, quick.gamma) == (1e-4, 0.5, 5e-4, 0.9, 0.99)
    with pytest.raises(ValueError, match="profile"):
        icsdice.ICSDICEConfig.for_profile(ENV, "huge")
    with pytest.raises(ValueError, match="policy_weights"):
        replace(quick, policy_weights="softmax")


def _final_state(path):
    return load_checkpoint(path)["modules"]


def test_resume_matches_uninterrupted_run(toy, tmp_path, monkeypatch):
    config = toy_config(steps=60, value_warmup=20, checkpoint_every=30)
    icsdice.train_icsdice(config, tmp_path / "straight", progress=False)

    real = icsdice.train_resumable

    def interrupted(name, modules, optimizers, update, steps, *args):
        real(name, modules, optimizers, update, steps // 2, *args)
        raise KeyboardInterrupt

    monkeypatch.setattr(icsdice, "train_resumable", interrupted)
    with pytest.raises(KeyboardInterrupt):
        icsdice.train_icsdice(config, tmp_path / "resumed", progress=False)
    assert not (tmp_path / "resumed" / "run.json").exists()
    assert load_checkpoint(tmp_path / "resumed" / "icsdice.pt")["step"] == 30
    monkeypatch.setattr(icsdice, "train_resumable", real)
    icsdice.train_icsdice(config, tmp_path / "resumed", progress=False)

    straight, resumed = _final_state(tmp_path / "straight" / "icsdice.pt"), _final_state(tmp_path / "resumed" / "icsdice.pt")
    assert int(resumed["counter"]["step"]) == 60
    for net in ("value", "cost", "policy"):
        for key, tensor in straight[net].items():
            assert torch.equal(tensor, resumed[net][key]), f"{net}.{key} differs after resume"
    # The cost did train after the warm-up (so the comparison covers it).
    fresh = icsdice.ICSDICE(config, 4, 2, -np.ones(2), np.ones(2))
    assert not torch.equal(fresh.cost.net[0].weight, straight["cost"]["net.0.weight"])


def test_other_config_in_same_out_is_refused(toy, tmp_path):
    config = toy_config(steps=10, value_warmup=5)
    icsdice.train_icsdice(config, tmp_path, progress=False)
    with pytest.raises(ValueError, match="different config"):
        icsdice.train_icsdice(replace(config, alpha=1e-3), tmp_path, progress=False)


def test_bad_env_id_raises_before_writing(tmp_path):
    with pytest.raises(KeyError, match="unknown ExICL env id"):
        icsdice.train_method("ExICL/NoSuchEnv-v0", "quick", 0, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("field", ["observations", "actions", "rewards"])
def test_nan_inputs_raise(monkeypatch, tmp_path, field):
    data = toy_data(n=10)
    bad = data.non_expert[0]
    values = getattr(bad, field).astype(np.float64).copy()
    values.flat[1] = np.nan
    broken = replace(bad, **{field: values})
    monkeypatch.setattr(icsdice, "load_offline_data", lambda env_id: OfflineData(ENV, data.expert, [broken, *data.non_expert[1:]]))
    with pytest.raises(ValueError, match="NaN"):
        icsdice.train_icsdice(toy_config(steps=5), tmp_path, progress=False)
    assert not (tmp_path / "icsdice.pt").exists()
