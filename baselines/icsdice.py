"""ICSDICE (Quan et al. 2024, "Learning Constraints from Offline Demonstrations via
Superior Distribution Correction Estimation"): an offline ICL baseline.

The learner knows the reward (from the data) but not the cost. A chi^2-DICE value
``nu(s)`` finds the best occupancy the data supports under the current learned cost
``c(s, a)``; the non-expert samples that occupancy uses ("superior" samples) beat
the expert on reward while looking feasible, so they must violate the true
constraint: their cost is raised, the expert's is lowered. A weighted-BC policy is
extracted from the same residuals. Each step draws one batch, a fraction
``expert_fraction`` (beta) of it expert, plus a batch of initial states, and updates
the three networks from the residuals of the value before its update:

* residual ``delta = r + gamma * (1 - term) * m * nu(s') - nu(s)``, with the cost mask
  ``m = 1[c(s, a) < cost_limit]`` (no gradient): a transition the current cost deems
  infeasible gets no bootstrap (it is treated as terminal). Truncations bootstrap.
* conjugate of the soft chi^2 f-divergence ``f(x) = (x - 1)^2`` on ``x >= 0``, written
  as in the paper's code: ``f*(y) = 1[y > -2] * y (y + 4) / 4`` (the exact conjugate is
  ``-1`` rather than 0 below -2; a constant, so the gradients are the same), and
  ``f*'(y) = max(0, y / 2 + 1)``, the optimal density ratio.
* value loss (the standard DICE dual, full gradient through ``nu(s)`` and ``nu(s')``)::

      L_nu = (1 - gamma) * mean_{s0} nu(s0) + alpha * mean_batch f*(delta / alpha)

* weights ``w = f*'(delta / alpha) = max(0, delta / (2 alpha) + 1)``; a non-expert
  sample is superior when ``w > 0``, i.e. ``delta > -2 alpha``.
* cost ``c = sigmoid(net(s, a))`` (or of the state only, ``cost_state_only``)::

      L_c = mean_{expert} c^2 + mean_{non-expert} 1[w > 0] (c - 1)^2 + cost_l2 * mean_{non-expert} c^2

  (the middle mean runs over the whole non-expert part of the batch, the indicator
  selecting the superior samples, as in the authors' code).
* policy: deterministic tanh policy, weighted BC on the whole batch::

      L_pi = mean_batch u ||pi(s) - a||^2,  u = m * min(weight, weight_clip)

  with ``weight = f*'(delta / alpha)`` (the DICE ratio, default: BC on the superior
  occupancy) or ``exp(delta / policy_temperature)`` (``policy_weights = "exp"``,
  temperature 1 being the authors' ``exp(delta)`` clipped at 10). On PointMaze-UMaze
  the exp weights barely separate the samples and the policy follows the violating
  shortcut (violation rate 1.0); the DICE weights mostly keep it on the expert's detour.

The cost only starts learning after ``value_warmup`` steps: with an unfitted value
every residual is near 0, every sample looks superior, and a sample whose cost
passes ``cost_limit`` is masked, stops being superior and keeps its cost (only the
small l2 term pulls it down), so an early start locks in a cost that is high
everywhere. ``cost_init_logit`` starts the cost near 0 for the same reason (a
sigmoid starting at 0.5 leaves unvisited states at 0.5).

Run directory::

    config.json            ICSDICEConfig
    obs_normalizer.json    observation mean / std (expert + non-expert training data)
    icsdice.pt             value, cost, policy + optimisers + step (resumable)
    run.json               method, env, seed, timings, data sizes, final losses
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Sequence

import gymnasium
import numpy as np
import torch
from torch import nn

from baselines.common import BatchedTorchPolicy, TanhPolicy, fit_normalizer, load_normalizer, mlp, train_resumable
from exicl_algos.atomic import write_json
from exicl_algos.checkpoints import load_checkpoint, read_json
from exicl_algos.constraint_metrics import constraint_auc, constraint_map_iou, labelled_pairs, training_experts
from exicl_algos.data import Trajectory, load_offline_data
from exicl_algos.evaluation import evaluate_batched_policy
from exicl_algos.exicl.diffusion import Normalizer
from exicl_algos.methods import RunConfigError, read_run
from exicl_envs.registry import get_entry  # importing exicl_envs registers the ids


@dataclass(frozen=True)
class ICSDICEConfig:
    env_id: str  # ExICL env id
    profile: str = "quick"  # "quick" (CPU minutes) or "paper"
    seed: int = 0  # torch init and batch-sampling seed
    steps: int = 5_000  # gradient steps (each updates value, cost and policy once)
    value_warmup: int = 2_000  # first steps update value and policy only (the cost waits for a fitted value)
    batch_size: int = 256  # transitions per step (and as many initial states)
    expert_fraction: float = 0.5  # beta: fraction of each batch drawn from expert data
    alpha: float = 1e-4  # DICE regularisation strength (f-divergence weight)
    gamma: float = 0.99  # discount
    cost_l2: float = 5e-4  # weight of the mean c^2 penalty on non-expert samples
    cost_limit: float = 0.9  # a transition with c(s, a) >= this gets no bootstrap and no BC weight
    cost_state_only: bool = True  # the cost net sees the state only (every ExICL constraint is on states)
    cost_init_logit: float = -3.0  # initial logit of c everywhere (sigmoid(-3) = 0.05): start sparse
    policy_weights: str = "dice"  # BC weights: "exp" = exp(delta / temperature), "dice" = f*'(delta / alpha)
    policy_temperature: float = 1.0  # BC weight exp(delta / temperature) ("exp" weights)
    weight_clip: float = 10.0  # BC weights clipped at this
    value_lr: float = 3e-4  # Adam, value net
    cost_lr: float = 3e-4  # Adam, cost net
    policy_lr: float = 3e-4  # Adam, policy
    hidden: tuple[int, ...] = (256, 256)  # MLP widths of all three networks
    held_out_fraction: float = 0.1  # expert trajectories kept out (the same split ExICL uses)
    expert_episodes: int | None = None  # train on this many expert trajectories (the scarce-expert track; None: all)
    checkpoint_every: int = 1_000  # steps between checkpoints

    def __post_init__(self) -> None:
        if not 0.0 < self.expert_fraction < 1.0:
            raise ValueError(f"expert_fraction must be in (0, 1), got {self.expert_fraction}")
        if self.alpha <= 0 or self.policy_temperature <= 0:
            raise ValueError("alpha and policy_temperature must be positive")
        if self.policy_weights not in ("exp", "dice"):
            raise ValueError(f"policy_weights must be 'exp' or 'dice', got {self.policy_weights!r}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma}")

    @classmethod
    def for_profile(cls, env_id: str, profile: str = "quick", seed: int = 0) -> ICSDICEConfig:
        if profile not in ("quick", "paper"):
            raise ValueError(f"unknown profile {profile!r}: 'quick' or 'paper'")
        get_entry(env_id)  # KeyError listing the known ids
        if profile == "quick":
            return cls(env_id=env_id, profile=profile, seed=seed)
        return cls(env_id=env_id, profile=profile, seed=seed, steps=1_000_000, value_warmup=10_000)

    @classmethod
    def from_dict(cls, raw: dict) -> ICSDICEConfig:
        return cls(**{**raw, "hidden": tuple(raw["hidden"])})


def f_star(y: torch.Tensor) -> torch.Tensor:
    """``1[y > -2] * y (y + 4) / 4``: the soft-chi^2 conjugate as the paper writes it."""
    return torch.where(y > -2, y * (y + 4) / 4, torch.zeros_like(y))


def f_star_prime(y: torch.Tensor) -> torch.Tensor:
    """``max(0, y / 2 + 1)``: the derivative of :func:`f_star`, the optimal density ratio."""
    return torch.relu(y / 2 + 1)


@dataclass(frozen=True)
class Transitions:
    """Flat transition tensors (normalised observations) of the training data."""

    obs: torch.Tensor  # (N, obs_dim) normalised s
    next_obs: torch.Tensor  # (N, obs_dim) normalised s'
    actions: torch.Tensor  # (N, act_dim)
    rewards: torch.Tensor  # (N,)
    terminals: torch.Tensor  # (N,) 1.0 where the episode terminated (no bootstrap)

    def __len__(self) -> int:
        return len(self.rewards)

    def take(self, idx: torch.Tensor) -> Transitions:
        return Transitions(*(t[idx] for t in (self.obs, self.next_obs, self.actions, self.rewards, self.terminals)))

    @staticmethod
    def cat(a: Transitions, b: Transitions) -> Transitions:
        return Transitions(*(torch.cat([x, y]) for x, y in zip(a.fields(), b.fields())))

    def fields(self) -> tuple[torch.Tensor, ...]:
        return self.obs, self.next_obs, self.actions, self.rewards, self.terminals


def check_trajectories(trajectories: Sequence[Trajectory], name: str) -> None:
    """ValueError when a set is empty or holds NaN / inf or inconsistent lengths."""
    if not trajectories:
        raise ValueError(f"ICSDICE needs {name} trajectories, got none")
    for k, t in enumerate(trajectories):
        if len(t.observations) != len(t.actions) + 1 or len(t.rewards) != len(t.actions) or len(t.actions) == 0:
            raise ValueError(f"{name} trajectory {k}: need T >= 1 actions/rewards and T + 1 observations")
        for field in ("observations", "actions", "rewards"):
            if not np.all(np.isfinite(getattr(t, field))):
                raise ValueError(f"{name} trajectory {k}: {field} contain NaN or inf")


def transitions(trajectories: Sequence[Trajectory], normalizer: Normalizer) -> Transitions:
    def cat(key):
        return np.concatenate([key(t) for t in trajectories])

    def f32(x):
        return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=torch.float32)

    return Transitions(
        obs=f32(normalizer.normalize(cat(lambda t: t.observations[:-1]))),
        next_obs=f32(normalizer.normalize(cat(lambda t: t.observations[1:]))),
        actions=f32(cat(lambda t: t.actions)),
        rewards=f32(cat(lambda t: t.rewards)),
        terminals=f32(cat(lambda t: t.terminations)),
    )


class CostNet(nn.Module):
    """``c(s, a) = sigmoid(MLP)`` in (0, 1) on normalised observations (and raw actions)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], state_only: bool, init_logit: float
    ) -> None:
        super().__init__()
        self.state_only = state_only
        self.net = mlp(obs_dim if state_only else obs_dim + act_dim, 1, hidden)
        last = self.net[-1]
        with torch.no_grad():  # start near c = sigmoid(init_logit) everywhere: a sparse cost
            last.weight.mul_(0.01)
            last.bias.fill_(init_logit)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = obs if self.state_only else torch.cat([obs, actions], -1)
        return torch.sigmoid(self.net(x)).squeeze(-1)


class StepCounter(nn.Module):
    """The step as a buffer, so it travels in the checkpoint with the networks."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("step", torch.zeros((), dtype=torch.long))


class ICSDICE:
    """The three networks, their optimisers and the one-step update."""

    def __init__(self, config: ICSDICEConfig, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray) -> None:
        self.config = config
        torch.manual_seed(config.seed)
        self.value = mlp(obs_dim, 1, config.hidden)
        self.cost = CostNet(obs_dim, act_dim, config.hidden, config.cost_state_only, config.cost_init_logit)
        self.policy = TanhPolicy(obs_dim, act_dim, config.hidden, low, high)
        self.counter = StepCounter()
        self.optimizers = {
            "value": torch.optim.Adam(self.value.parameters(), lr=config.value_lr),
            "cost": torch.optim.Adam(self.cost.parameters(), lr=config.cost_lr),
            "policy": torch.optim.Adam(self.policy.parameters(), lr=config.policy_lr),
        }

    @property
    def modules(self) -> dict[str, nn.Module]:
        return {"value": self.value, "cost": self.cost, "policy": self.policy, "counter": self.counter}

    def nu(self, obs: torch.Tensor) -> torch.Tensor:
        return self.value(obs).squeeze(-1)

    def residual(self, batch: Transitions, mask: torch.Tensor) -> torch.Tensor:
        """``delta = r + gamma (1 - term) m nu(s') - nu(s)`` (differentiable in nu)."""
        bootstrap = self.config.gamma * (1 - batch.terminals) * mask
        return batch.rewards + bootstrap * self.nu(batch.next_obs) - self.nu(batch.obs)

    def feasible_mask(self, batch: Transitions) -> torch.Tensor:
        with torch.no_grad():
            return (self.cost(batch.obs, batch.actions) < self.config.cost_limit).float()

    def update(self, expert: Transitions, non_expert: Transitions, initial: torch.Tensor) -> dict[str, float]:
        """One step on value, cost and policy; all three use the residual of the value
        before its step. Batches are drawn from a generator seeded by (seed, step), so
        a resumed run repeats an uninterrupted one exactly."""
        c = self.config
        step = int(self.counter.step)
        g = torch.Generator().manual_seed(c.seed * 1_000_003 + step)
        n_expert = max(1, int(round(c.batch_size * c.expert_fraction)))
        n_other = max(1, c.batch_size - n_expert)
        e_idx = torch.randint(0, len(expert), (n_expert,), generator=g)
        o_idx = torch.randint(0, len(non_expert), (n_other,), generator=g)
        s0 = initial[torch.randint(0, len(initial), (c.batch_size,), generator=g)]
        batch = Transitions.cat(non_expert.take(o_idx), expert.take(e_idx))  # non-expert first
        is_other = torch.arange(len(batch)) < n_other

        # Value: the DICE dual under the current cost mask.
        mask = self.feasible_mask(batch)
        delta = self.residual(batch, mask)
        value_loss = (1 - c.gamma) * self.nu(s0).mean() + c.alpha * f_star(delta / c.alpha).mean()
        self.optimizers["value"].zero_grad()
        value_loss.backward()
        self.optimizers["value"].step()
        delta = delta.detach()

        # Cost: expert down, superior non-expert up (after the value warm-up).
        superior = (f_star_prime(delta / c.alpha) > 0).float()
        cost = self.cost(batch.obs, batch.actions)
        other_cost = cost[is_other]
        cost_loss = (
            (cost[~is_other] ** 2).mean()
            + (superior[is_other] * (other_cost - 1) ** 2).mean()
            + c.cost_l2 * (other_cost**2).mean()
        )
        if step >= c.value_warmup:
            self.optimizers["cost"].zero_grad()
            cost_loss.backward()
            self.optimizers["cost"].step()

        # Policy: weighted BC on feasible-looking samples.
        if c.policy_weights == "exp":
            weights = mask * torch.exp(delta / c.policy_temperature).clamp(max=c.weight_clip)
        else:
            weights = mask * f_star_prime(delta / c.alpha).clamp(max=c.weight_clip)
        bc = ((self.policy(batch.obs) - batch.actions) ** 2).sum(-1)
        policy_loss = (weights * bc).mean()
        self.optimizers["policy"].zero_grad()
        policy_loss.backward()
        self.optimizers["policy"].step()

        self.counter.step += 1
        return {
            "value_loss": value_loss.item(),
            "cost_loss": cost_loss.item(),
            "policy_loss": policy_loss.item(),
            "superior_fraction": superior[is_other].mean().item(),
            "expert_superior_fraction": superior[~is_other].mean().item(),
            "masked_fraction": 1.0 - mask.mean().item(),
        }


def _split(data, config: ICSDICEConfig) -> tuple[list[Trajectory], list[Trajectory]]:
    train_idx = training_experts(len(data.expert), config.held_out_fraction, config.seed, config.expert_episodes)
    expert = [data.expert[i] for i in train_idx]
    check_trajectories(expert, "expert")
    check_trajectories(data.non_expert, "non-expert")
    return expert, list(data.non_expert)


def train_icsdice(config: ICSDICEConfig, out: Path, progress: bool = True) -> ICSDICE:
    """Train value, cost and policy jointly; rerun with the same ``out`` to resume."""
    get_entry(config.env_id)  # a clear KeyError before anything is written
    out = Path(out)
    recorded = out / "config.json"
    if recorded.is_file() and read_json(recorded) != json.loads(json.dumps(asdict(config))):
        raise RunConfigError(f"{out} holds a run with a different config; use another --out")
    started = time.time()

    expert_trajs, other_trajs = _split(load_offline_data(config.env_id), config)
    out.mkdir(parents=True, exist_ok=True)  # after the data loaded: a missing dataset leaves no directory
    write_json(recorded, asdict(config))
    all_obs = np.concatenate([t.observations for t in expert_trajs + other_trajs])
    normalizer = fit_normalizer(out / "obs_normalizer.json", all_obs)
    expert, non_expert = transitions(expert_trajs, normalizer), transitions(other_trajs, normalizer)
    initial = torch.as_tensor(
        normalizer.normalize(np.stack([t.observations[0] for t in expert_trajs + other_trajs])), dtype=torch.float32
    )

    space = gymnasium.make(config.env_id).action_space
    learner = ICSDICE(config, all_obs.shape[1], expert.actions.shape[1], space.low, space.high)
    losses = train_resumable(
        "icsdice", learner.modules, learner.optimizers,
        lambda _generator: learner.update(expert, non_expert, initial),
        config.steps, config.seed, out / "icsdice.pt", config.checkpoint_every, progress,
    )
    write_json(
        out / "run.json",
        {
            "method": "icsdice",
            "env_id": config.env_id,
            "profile": config.profile,
            "seed": config.seed,
            "wall_clock_s": round(time.time() - started, 1),
            "expert_transitions": len(expert),
            "non_expert_transitions": len(non_expert),
            "pairs_consumed": config.steps * config.batch_size,
            "final_losses": losses,
        },
    )
    return learner


def load_learner(run_dir: Path) -> tuple[ICSDICEConfig, ICSDICE, Normalizer]:
    """Config, trained networks and normaliser of a finished run."""
    run_dir = Path(run_dir)
    read_run(run_dir)
    config = ICSDICEConfig.from_dict(read_json(run_dir / "config.json"))
    normalizer = load_normalizer(run_dir / "obs_normalizer.json")
    space = gymnasium.make(config.env_id).action_space
    learner = ICSDICE(config, normalizer.dim, space.shape[0], space.low, space.high)
    state = load_checkpoint(run_dir / "icsdice.pt")
    for key, module in learner.modules.items():
        module.load_state_dict(state["modules"][key])
    for module in learner.modules.values():
        module.eval()
    return config, learner, normalizer


def pair_cost(cost: CostNet, normalizer: Normalizer):
    """The learned cost as a function of raw ``(N, obs_dim + act_dim)`` pairs."""

    def fn(pairs: np.ndarray) -> np.ndarray:
        pairs = np.asarray(pairs, dtype=np.float64)
        obs = torch.as_tensor(normalizer.normalize(pairs[:, : normalizer.dim]), dtype=torch.float32)
        actions = torch.as_tensor(pairs[:, normalizer.dim :], dtype=torch.float32)
        with torch.no_grad():
            return cost(obs, actions).numpy().astype(np.float64)

    return fn


def train_method(
    env_id: str, profile: str, seed: int, out: Path, progress: bool = True, expert_episodes: int | None = None
) -> None:
    """The benchmark's uniform entry point (see ``exicl_algos.methods``)."""
    train_icsdice(replace(ICSDICEConfig.for_profile(env_id, profile, seed), expert_episodes=expert_episodes), out, progress)


def evaluate_run(run_dir: Path, episodes: int, seed: int, progress: bool = False) -> dict:
    """Policy metrics in the env, plus the AUC (and on PointMaze the map IoU) of the learned cost."""
    config, learner, normalizer = load_learner(run_dir)
    result = evaluate_batched_policy(
        config.env_id, BatchedTorchPolicy(learner.policy, normalizer), episodes, seed=seed, progress=progress
    )
    cost_fn = pair_cost(learner.cost, normalizer)
    pairs, labels = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)
    result.update(
        method="icsdice",
        run=str(run_dir),
        constraint_set_size=1,
        auc_mean=constraint_auc(cost_fn, pairs, labels),
        iou_mean=constraint_map_iou(cost_fn, config.env_id, pairs) if get_entry(config.env_id).suite == "pointmaze" else None,
        pairs_consumed=read_run(run_dir).get("pairs_consumed"),
    )
    return result


def learned_cost(run_dir: Path):
    """The learned cost c(s, a) in (0, 1) of a finished run, on raw (s, a) pairs (for the figures)."""
    _, learner, normalizer = load_learner(run_dir)
    return pair_cost(learner.cost, normalizer)
