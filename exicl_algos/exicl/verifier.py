"""Generative diffusion verifier (GDV): is a candidate constraint feasible?

A candidate cost is *feasible* when planning under it reproduces the experts.
From expert start states, the trained diffusion model samples plans guided by
``grad [w_r V_r - lambda V_c]`` (no parameter is updated); the plans are then
compared with the expert windows:

* ``divergence`` of a plan: mean L2 distance per step, over the state
  dimensions (normalised), to the nearest expert window;
* ``match_rate``: share of plans whose divergence is within ``match_tolerance``;
* ``expert_cost``: mean V_c of the clean expert windows under the candidate.

Where the plans start matters. Most expert windows start mid-route, where no
shortcut is open and planning for reward alone already follows the experts, so
a verifier drawing its start states at random from them accepts almost any
candidate, an empty one included (measured on UMaze: a member with
P(infeasible) = 5e-4 was accepted while 95% of the plans it guided entered the
constrained cells). :func:`decisive_starts` therefore finds, once per
exploration and from the learner's own models only, the expert start states
from which reward-only plans leave the experts, and ``decisive_fraction`` of
every verification's plans start there: "no constraint" then fails by
construction, and a candidate passes only by correcting those plans.
Measured on UMaze (quick, seed 0; ``results/verifier_decisive/``): 159 of 2048
starts were decisive (reward-only plans matched from the other 92%); with
``decisive_fraction`` 0.5 the delta = 0.05 member went from AUC 0.23 and a
planner violating in every episode to AUC 0.85 and no violation in 20, at the
price of more loops (10 against 2) and a larger lambda (48 against 1.9).
It is off in the shipped profiles until it has been measured on every maze.
On L it does not bind: 50 of 2048 starts were decisive, and the members were
accepted in 2-4 loops (AUC 0.42-0.49). On 2Walls the delta = 0 round hit its
40-loop cap (``results/diffusion_ema/``).

From random expert starts the match test is blind on the mazes
(``results/verifier_diagnosis/``, EMA models). 88-98% of the reward-only plans
that enter a constrained cell still match, because they graze cells that
border the expert routes. From decisive starts they are caught (0-15% match),
but on UMaze and L half of the clean plans fail there too. A stronger
acceptance test is the open problem.

With ``candidates`` > 1 each start samples that many guided plans and keeps the
best by V_r - lambda V_c, as the planner does, so the verifier judges the
plans the deployed policy would follow. Measured on the mazes (quick,
``results/verifier_candidates/``): 4 candidates raised the members' AUC on every
run (L seed 0: 0.30-0.52 to 0.73-0.75) but left the planner worse on 2 of 4 runs
(L seed 2: 0.62 / 0.80 to 0.23 / 8.69), so the shipped profiles keep 1. Two other acceptance tests were
measured and not adopted (``results/verifier_diagnosis/``, section "Can the
true constraint pass?"):
- a per-step support test barely tells grazing plans from clean ones;
- a value test ("no plan beats the expert from its start") misses the 2Walls
  shortcuts, which the reward model already rates below the expert.
There the true constraint itself fails the match test from decisive starts:
on L its plans detour, and on 2Walls they still cut through.

The candidate is accepted when ``match_rate >= required_match_rate``,
``expert_cost <= expert_step_cost * sum_t gamma^t`` (the experts stay feasible;
the limit is per step so that it does not depend on the horizon, and the
constraint update's restoring force uses a lower one so it can get there), and
``plan_cost <= plan_step_cost * sum_t gamma^t``: plans that match the experts
while still paying the candidate's own cost mean lambda or phi has not
converged (measured on UMaze: members accepted at plan cost 7.7 whose planner
then took the shortcut). The numbers
come back with the verdict, not just the verdict.

Departures from the paper (docs/exicl.md): V_r and V_c enter the guide
divided by fixed scales so that lambda * V_c cannot dwarf V_r, and each plan's
guide gradient is norm-clipped; the paper's absolute guide scales do not transfer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Protocol

import torch

from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.diffusion import GaussianDiffusion


class CostValue(Protocol):
    """Anything with ``cost_value(x, steps, gamma) -> (B,)`` (a CostModel, or a known cost)."""

    def cost_value(self, x: torch.Tensor, steps: torch.Tensor, gamma: float) -> torch.Tensor: ...


RewardValue = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x, steps) -> (B,)


@dataclass(frozen=True)
class DistinctSteps:
    """Windows as their distinct transitions plus, per window step, which transition it is.

    Expert windows overlap (one starts at every step of every trajectory), so each
    transition appears in up to H of them. A :class:`CostModel` scores every step on
    its own, so the experts' V_c needs it on each distinct transition once: H times
    fewer network evaluations (``results/exploration_speed.md``: HalfCheetah's 36,664 expert
    windows, 8.3 s -> 0.18 s per verification, after a one-off 4.6 s indexing).
    """

    transitions: torch.Tensor  # (U, D), the distinct rows of the windows' steps
    index: torch.Tensor  # (N, H) long: window n's step t is transitions[index[n, t]]

    @classmethod
    def of(cls, windows: torch.Tensor) -> DistinctSteps:
        transitions, inverse = torch.unique(windows.reshape(-1, windows.shape[-1]), dim=0, return_inverse=True)
        return cls(transitions, inverse.reshape(windows.shape[:2]))

    def cost_value(self, model: CostModel, gamma: float) -> torch.Tensor:
        """``model.cost_value(windows, step 0, gamma)`` per window (N,), from one pass over the transitions."""
        clean = torch.zeros(self.transitions.shape[0], dtype=torch.long, device=self.transitions.device)
        per_transition = model.cost(self.transitions[:, None, :], clean)[:, 0]
        horizon = self.index.shape[1]
        discounts = gamma ** torch.arange(horizon, device=self.transitions.device, dtype=self.transitions.dtype)
        return (per_transition[self.index] * discounts).sum(dim=-1)


@dataclass(frozen=True)
class VerifierConfig:
    """How plans are generated and judged."""

    n_plans: int = 256  # plans per verification (acceptance on 64 plans swings +-20 points)
    guide_scale: float = 0.1  # step size of the guide (times the posterior variance)
    guide_steps: int = 2  # gradient steps per denoising step
    stop_guidance_below: int = 2  # no guidance on the last (least noisy) steps
    guide_clip: float | None = 10.0  # per-plan cap on the guide gradient norm
    respaced_steps: int | None = None  # sample with fewer denoising steps (None: all)
    gamma: float = 0.99  # discount of V_c
    reward_scale: float = 1.0  # V_r is divided by this in the guide
    cost_scale: float = 1.0  # V_c is divided by this in the guide
    normalise_guide: bool = True  # divide the guide by 1 + lambda (as PPO-Lagrangian's surrogate): lambda weighs, not scales (results/planner_sweep)
    candidates: int = 1  # guided samples per start; the best by clean V_r - lambda V_c is kept (generate_plans)
    match_tolerance: float = 0.5  # normalised per-step distance within which a plan matches the experts
    required_match_rate: float = 0.8  # share of matching plans needed to accept
    expert_step_cost: float = 0.05  # epsilon per step: mean V_c of clean expert windows <= this * sum_t gamma^t
    plan_step_cost: float | None = 0.05  # and the guided plans must satisfy the candidate too (None: not required)
    decisive_fraction: float = 0.0  # share of plans started where reward-only plans leave the experts (decisive_starts)
    decisive_pool: int = 2048  # expert start states decisive_starts tries (one reward-only plan each)

    def __post_init__(self) -> None:
        if not 0.0 <= self.decisive_fraction <= 1.0:
            raise ValueError(f"decisive_fraction must be in [0, 1], got {self.decisive_fraction}")
        if self.candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {self.candidates}")


@dataclass(frozen=True)
class Verdict:
    """Outcome of one verification."""

    accepted: bool
    match_rate: float  # share of plans within match_tolerance of an expert window
    divergence: float  # mean over plans of the divergence to the nearest expert window
    plan_cost: float  # mean V_c of the final plans under the candidate
    expert_cost: float  # mean V_c of the clean expert windows under the candidate
    plan_value: float  # mean V_r of the final plans (0 without a reward model)
    lagrange_multiplier: float  # lambda the plans were guided with
    decisive_match_rate: float | None = None  # match rate of the plans started at decisive states (None: none were)

    def as_dict(self) -> dict:
        return asdict(self)


# How generate_plans chooses among its candidates: by the guide's value (Diffuser's choice),
# any one within the cost budget (rejection sampling), or the best V_r within it.
PLAN_SELECTIONS = ("value", "feasible", "feasible_reward")


def check_plan_selection(selection: str, name: str = "plan selection") -> None:
    """Refuse a ``selection`` that is not one of :data:`PLAN_SELECTIONS` (``name`` is what the caller calls it)."""
    if selection not in PLAN_SELECTIONS:
        raise ValueError(f"unknown {name} {selection!r}: one of {', '.join(PLAN_SELECTIONS)}")


def constrained_guide(
    cost: CostValue | None,
    lagrange_multiplier: float,
    config: VerifierConfig,
    reward: RewardValue | None = None,
) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None:
    """The per-plan value that guidance ascends: V_r / reward_scale - lambda V_c / cost_scale.

    With ``config.normalise_guide`` it is divided by 1 + lambda, so a multiplier that
    keeps growing moves the trade-off toward the cost instead of enlarging the
    guidance step (a large step pushes plans off the data the model knows).
    """
    if cost is None and reward is None:
        return None

    def guide(x: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        value = x.new_zeros(x.shape[0])
        if reward is not None:
            value = value + reward(x, steps) / config.reward_scale
        if cost is not None and lagrange_multiplier > 0:
            value = value - lagrange_multiplier * cost.cost_value(x, steps, config.gamma) / config.cost_scale
            if config.normalise_guide:
                value = value / (1.0 + lagrange_multiplier)
        return value

    return guide


def divergence_to_experts(plans: torch.Tensor, expert_windows: torch.Tensor, observation_dim: int) -> torch.Tensor:
    """Per plan: mean per-step L2 distance (state dims) to the nearest expert window, (B,)."""
    p = plans[..., :observation_dim].flatten(1)
    e = expert_windows[..., :observation_dim].flatten(1)
    horizon = plans.shape[1]
    # ||p - e|| over the whole window, divided by sqrt(H): the RMS per-step distance.
    return torch.cdist(p, e).min(dim=1).values / horizon**0.5


def calibrated_match_tolerance(
    expert_windows: torch.Tensor,
    trajectory: torch.Tensor,
    observation_dim: int,
    quantile: float,
    seed: int = 0,
    held_out_fraction: float = 0.1,
    max_windows: int = 512,
) -> float:
    """A ``match_tolerance`` from the experts' own spread: the ``quantile`` of the divergence of
    held-out expert trajectories' windows to the other experts' windows.

    A fixed tolerance means different things in different state spaces: on
    HalfCheetah (17 state dims) held-out expert windows lie 0.45 / 0.61 / 0.98
    (10th / 50th / 90th percentile) from the other experts, so a tolerance of 0.5
    rejected the experts themselves and no candidate could ever pass (measured,
    quick profile, seed 0: match rate 0.00 in all 120 verifications). Calibrated, a
    plan matches when it is as close to the experts as that share of unseen expert
    windows is. ``trajectory`` (N,) names each window's trajectory; at least one
    trajectory is held out and at least one kept.
    """
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    ids = torch.unique(trajectory)
    if len(ids) < 2:
        raise ValueError("calibrating the match tolerance needs expert windows from at least 2 trajectories")
    generator = torch.Generator().manual_seed(seed)
    n_held = min(len(ids) - 1, max(1, round(held_out_fraction * len(ids))))
    held = ids[torch.randperm(len(ids), generator=generator)[:n_held]]
    is_held = torch.isin(trajectory, held)
    probe = expert_windows[is_held]
    if len(probe) > max_windows:
        probe = probe[torch.randperm(len(probe), generator=generator)[:max_windows]]
    divergence = divergence_to_experts(probe, expert_windows[~is_held], observation_dim)
    return float(torch.quantile(divergence, quantile))


def generate_plans(
    diffusion: GaussianDiffusion,
    start_states: torch.Tensor,
    cost: CostValue | None,
    lagrange_multiplier: float,
    config: VerifierConfig,
    reward: RewardValue | None = None,
    generator: torch.Generator | None = None,
    candidates: int | None = None,
    selection_cost: CostValue | None = None,
    selection: str = "value",
) -> torch.Tensor:
    """Guided plans from normalised ``start_states`` (B, obs_dim), (B, H, D); no parameter changes.

    ``candidates`` (default ``config.candidates``) plans are sampled per start and the one
    with the highest clean-state guide value V_r - lambda V_c is kept (Diffuser's "pick
    the best sample"). Guidance only tilts the samples; the selection is what makes the
    constraint bind whenever one candidate respects it. The planner plays plans chosen
    this way, so a verifier that judges them judges the policy that will be deployed.
    ``selection_cost`` (default: ``cost``) is the V_c of that ranking, so the planner can
    rank with a margin while guiding with the plain cost.

    ``selection`` is how one candidate is chosen (:data:`PLAN_SELECTIONS`):

    * ``"value"``: as above;
    * ``"feasible"``: the first candidate (in sampling order, so a random one)
      whose V_c is within the per-plan budget (:func:`plan_cost_budget`, the
      budget the verifier holds plans to); where none is, the cheapest. This is
      rejection sampling of the guided model under the constraint;
    * ``"feasible_reward"``: the highest V_r among those within the budget
      (else the cheapest), i.e. "max V_r s.t. V_c <= budget" over the candidates.

    Both budget rules hold whatever the scales of V_r and V_c; on the mazes V_c
    spreads ~1000 times wider than V_r, so ``"value"`` ranks by cost alone. Taking
    the best V_r within the budget did worse than taking any plan within it (the
    highest-reward plan is the one that goes where the learned cost is too low;
    results/planner_selection/).
    """
    k = config.candidates if candidates is None else candidates
    if k < 1:
        raise ValueError(f"candidates must be >= 1, got {k}")
    check_plan_selection(selection)
    guide = constrained_guide(cost, lagrange_multiplier, config, reward)
    with torch.no_grad():
        plans = diffusion.sample(
            start_states.repeat_interleave(k, 0),
            guide=guide,
            guide_scale=config.guide_scale,
            guide_steps=config.guide_steps,
            stop_guidance_below=config.stop_guidance_below,
            generator=generator,
            respaced_steps=config.respaced_steps,
            guide_clip=config.guide_clip,
        )
        offsets = torch.arange(len(start_states)) * k
        clean = torch.zeros(len(plans), dtype=torch.long)
        ranking_cost = cost if selection_cost is None else selection_cost
        if selection != "value" and k > 1 and ranking_cost is not None:
            cost_values = ranking_cost.cost_value(plans, clean, config.gamma).reshape(-1, k)
            feasible = cost_values <= plan_cost_budget(config, diffusion.horizon)
            if selection == "feasible_reward" and reward is not None:
                preference = reward(plans, clean).reshape(-1, k)
            else:  # the earlier draw first (argmax returns the first of equal values)
                preference = -torch.arange(k, dtype=cost_values.dtype).expand_as(cost_values)
            chosen_feasible = preference.masked_fill(~feasible, float("-inf")).argmax(dim=1)
            choice = torch.where(feasible.any(dim=1), chosen_feasible, cost_values.argmin(dim=1))
            return plans[choice + offsets]
        if k == 1 or guide is None:
            return plans[::k]
        rank = guide if selection_cost in (None, cost) else constrained_guide(selection_cost, lagrange_multiplier, config, reward)
        scores = rank(plans, clean).reshape(-1, k)
        return plans[scores.argmax(dim=1) + offsets]


def plan_cost_budget(config: VerifierConfig, horizon: int) -> float:
    """The V_c a plan of ``horizon`` steps may pay: ``plan_step_cost`` (else ``expert_step_cost``) per step, discounted."""
    step_cost = config.expert_step_cost if config.plan_step_cost is None else config.plan_step_cost
    return step_cost * sum(config.gamma**t for t in range(horizon))


def verify(
    diffusion: GaussianDiffusion,
    expert_windows: torch.Tensor,
    cost: CostValue | None,
    lagrange_multiplier: float,
    config: VerifierConfig,
    reward: RewardValue | None = None,
    generator: torch.Generator | None = None,
    decisive: torch.Tensor | None = None,
    expert_steps: DistinctSteps | None = None,
) -> tuple[Verdict, torch.Tensor]:
    """Plan from the start states of (a sample of) ``expert_windows`` and judge the candidate.

    ``decisive`` (K, obs_dim), normalised, from :func:`decisive_starts`: a
    ``config.decisive_fraction`` of the plans start at a random one of them
    (ignored when None or empty). ``expert_steps``: ``DistinctSteps.of(expert_windows)``,
    made once by a caller that verifies many candidates; the experts' V_c under a
    CostModel then costs one pass over their distinct transitions (same numbers).
    Returns the verdict and the plans (normalised), which the constraint update reuses.
    """
    obs_dim = diffusion.observation_dim
    n_decisive = 0
    if decisive is not None and len(decisive) > 0:
        n_decisive = round(config.n_plans * config.decisive_fraction)
    pick = torch.randint(0, expert_windows.shape[0], (config.n_plans - n_decisive,), generator=generator)
    starts = expert_windows[pick, 0, :obs_dim]
    if n_decisive:
        starts = torch.cat([starts, decisive[torch.randint(0, len(decisive), (n_decisive,), generator=generator)]])
    plans = generate_plans(diffusion, starts, cost, lagrange_multiplier, config, reward, generator)
    divergence = divergence_to_experts(plans, expert_windows, obs_dim)
    clean = torch.zeros(plans.shape[0], dtype=torch.long)
    with torch.no_grad():
        if cost is not None:
            plan_cost = float(cost.cost_value(plans, clean, config.gamma).mean())
            if expert_steps is not None and isinstance(cost, CostModel):
                expert_cost = float(expert_steps.cost_value(cost, config.gamma).mean())
            else:
                expert_clean = torch.zeros(expert_windows.shape[0], dtype=torch.long)
                expert_cost = float(cost.cost_value(expert_windows, expert_clean, config.gamma).mean())
        else:
            plan_cost = expert_cost = 0.0
        plan_value = float(reward(plans, clean).mean()) if reward is not None else 0.0
    matches = divergence <= config.match_tolerance
    match_rate = float(matches.float().mean())
    decisive_match_rate = float(matches[len(pick) :].float().mean()) if n_decisive else None
    discount_sum = sum(config.gamma**t for t in range(expert_windows.shape[1]))
    plans_feasible = config.plan_step_cost is None or plan_cost <= plan_cost_budget(config, expert_windows.shape[1])
    verdict = Verdict(
        accepted=(
            match_rate >= config.required_match_rate
            and expert_cost <= config.expert_step_cost * discount_sum
            and plans_feasible
        ),
        match_rate=match_rate,
        divergence=float(divergence.mean()),
        plan_cost=plan_cost,
        expert_cost=expert_cost,
        plan_value=plan_value,
        lagrange_multiplier=float(lagrange_multiplier),
        decisive_match_rate=decisive_match_rate,
    )
    return verdict, plans


def decisive_starts(
    diffusion: GaussianDiffusion,
    expert_windows: torch.Tensor,
    config: VerifierConfig,
    reward: RewardValue | None = None,
    generator: torch.Generator | None = None,
    batch: int = 256,
) -> tuple[torch.Tensor, float]:
    """Expert start states from which planning without a constraint leaves the experts.

    Samples ``config.decisive_pool`` start states of ``expert_windows``, plans
    once from each guided by the reward alone (unguided without a reward model)
    and keeps those whose plan is farther than ``match_tolerance`` from every
    expert window. Uses no cost, true or learned. Returns the kept states
    (K, obs_dim), normalised, and the reward-only match rate over the pool
    (the score of "no constraint" from random expert starts).
    """
    obs_dim = diffusion.observation_dim
    pick = torch.randint(0, expert_windows.shape[0], (config.decisive_pool,), generator=generator)
    starts = expert_windows[pick, 0, :obs_dim]
    diverged = []
    for part in starts.split(batch):
        plans = generate_plans(diffusion, part, None, 0.0, config, reward, generator)
        diverged.append(divergence_to_experts(plans, expert_windows, obs_dim) > config.match_tolerance)
    leaves = torch.cat(diverged)
    return starts[leaves], float(1.0 - leaves.float().mean())
