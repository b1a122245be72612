"""Generative diffusion verifier (GDV): is a candidate constraint feasible?

From expert start states the trained diffusion model samples plans guided by the
candidate's cost (no parameter is updated), and the candidate is accepted when the
plans match the expert windows, the experts stay within their cost limit and the
plans within theirs. The numbers come back with the verdict. How the test was
built and where it is blind: docs/exicl.md, "The verifier".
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
    fewer network evaluations (docs/exicl.md, "Speed").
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

    def feasibility(self, model: CostModel) -> torch.Tensor:
        """``model.feasibility(windows, step 0)`` per window step (N, H), from one pass over the transitions."""
        clean = torch.zeros(self.transitions.shape[0], dtype=torch.long, device=self.transitions.device)
        return model.feasibility(self.transitions[:, None, :], clean)[:, 0][self.index]


@dataclass(frozen=True)
class VerifierConfig:
    """How the verifier samples plans and judges them (the planner samples with the same settings)."""

    n_plans: int = 256  # plans per verification (acceptance on 64 plans swings +-20 points)
    opening_share: float = 0.0  # share of them started from the experts' episode first states, where the planner starts (0: all from random expert windows)
    guide_scale: float = 0.1  # step size of the guide (times the posterior variance)
    guide_steps: int = 2  # gradient steps per denoising step
    stop_guidance_below: int = 2  # no guidance on the last (least noisy) denoising steps
    guide_clip: float | None = 10.0  # per-plan cap on the guide gradient's norm (None: no cap)
    respaced_steps: int | None = None  # sample with this many denoising steps (None: all)
    normalise_guide: bool = True  # divide the guide by 1 + lambda, so lambda weighs the cost instead of scaling the step
    match_tolerance: float = 0.5  # normalised per-step distance within which a plan matches an expert window
    opening_match_tolerance: float | None = None  # the same for the plans started from episode first states (None: match_tolerance)
    required_match_rate: float = 0.8  # share of matching plans needed to accept
    expert_step_cost: float = 0.05  # acceptance: mean V_c of clean expert windows <= this per step, discounted
    plan_step_cost: float | None = 0.05  # acceptance: mean V_c of the plans <= this per step (None: not required); also the planner's budget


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

    def as_dict(self) -> dict:
        return asdict(self)


def plan_starts(
    expert_windows: torch.Tensor,
    n_plans: int,
    observation_dim: int,
    generator: torch.Generator | None = None,
    opening_states: torch.Tensor | None = None,
    opening_share: float = 0.0,
) -> torch.Tensor:
    """The verifier's ``n_plans`` start states (n_plans, obs_dim): the first states of random expert
    windows, of which the first ``round(opening_share * n_plans)`` are random ``opening_states``
    (the experts' episode first states, which a uniform draw of windows almost never holds)."""
    pick = torch.randint(0, expert_windows.shape[0], (n_plans,), generator=generator)
    starts = expert_windows[pick, 0, :observation_dim]
    n_opening = round(opening_share * n_plans)
    if n_opening:
        if opening_states is None or not len(opening_states):
            raise ValueError("opening_share > 0 needs the experts' episode first states (opening_states)")
        starts[:n_opening] = opening_states[torch.randint(0, len(opening_states), (n_opening,), generator=generator)]
    return starts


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
    *,
    gamma: float,
) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None:
    """The per-plan value that guidance ascends: V_r - lambda V_c (None without a cost and a reward).

    With ``config.normalise_guide`` it is divided by 1 + lambda, so a multiplier that
    keeps growing moves the trade-off toward the cost instead of enlarging the
    guidance step (a large step pushes plans off the data the model knows).
    """
    if cost is None and reward is None:
        return None

    def guide(x: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        value = x.new_zeros(x.shape[0])
        if reward is not None:
            value = value + reward(x, steps)
        if cost is not None and lagrange_multiplier > 0:
            value = value - lagrange_multiplier * cost.cost_value(x, steps, gamma)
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

    A fixed tolerance means different things in different state spaces (docs/exicl.md,
    "The verifier"); calibrated, a plan matches when it is as close to the experts as
    that share of unseen expert windows is. ``trajectory`` (N,) names each window's
    trajectory; at least one trajectory is held out and at least one kept.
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


def calibrated_opening_tolerance(
    expert_windows: torch.Tensor, trajectory: torch.Tensor, window_steps: torch.Tensor, observation_dim: int, quantile: float
) -> float:
    """:func:`calibrated_match_tolerance` for plans from episode first states: the ``quantile`` of
    the divergence of each expert trajectory's first window to the other trajectories' windows.

    The opening steps of an episode are few and move fast, so a typical window's spread says
    little about them; with one first window per trajectory, each is held out in turn.
    """
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    first = (window_steps == 0).nonzero().flatten()
    if len(torch.unique(trajectory[first])) < 2:
        raise ValueError("calibrating the opening tolerance needs the first windows of at least 2 expert trajectories")
    divergence = torch.cat([
        divergence_to_experts(expert_windows[i : i + 1], expert_windows[trajectory != trajectory[i]], observation_dim)
        for i in first.tolist()
    ])
    return float(torch.quantile(divergence, quantile))


def generate_plans(
    diffusion: GaussianDiffusion,
    start_states: torch.Tensor,
    cost: CostValue | None,
    lagrange_multiplier: float,
    config: VerifierConfig,
    reward: RewardValue | None = None,
    generator: torch.Generator | None = None,
    *,
    gamma: float,
    candidates: int = 1,
    selection: str = "value",
) -> torch.Tensor:
    """Guided plans from normalised ``start_states`` (B, obs_dim), (B, H, D); no parameter changes.

    ``candidates`` plans are sampled per start (``config`` says how) and one is kept,
    chosen by ``selection`` (:data:`PLAN_SELECTIONS`):

    * ``"value"``: the highest clean-state guide value V_r - lambda V_c (Diffuser's
      "pick the best sample");
    * ``"feasible"``: the first candidate (in sampling order, so a random one) whose
      V_c is within :func:`plan_cost_budget`, else the cheapest: rejection sampling
      of the guided model under the constraint;
    * ``"feasible_reward"``: the highest V_r among those within the budget, else the
      cheapest ("max V_r s.t. V_c <= budget" over the candidates).

    Guidance only tilts the samples; the selection makes the constraint bind whenever
    one candidate respects it. The budget rules hold whatever the scales of V_r and V_c.
    """
    k = candidates
    if k < 1:
        raise ValueError(f"candidates must be >= 1, got {k}")
    check_plan_selection(selection)
    guide = constrained_guide(cost, lagrange_multiplier, config, reward, gamma=gamma)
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
        if k == 1:
            return plans
        offsets = torch.arange(len(start_states)) * k
        clean = torch.zeros(len(plans), dtype=torch.long)
        if selection != "value" and cost is not None:
            cost_values = cost.cost_value(plans, clean, gamma).reshape(-1, k)
            feasible = cost_values <= plan_cost_budget(config, diffusion.horizon, gamma)
            if selection == "feasible_reward" and reward is not None:
                preference = reward(plans, clean).reshape(-1, k)
            else:  # the earlier draw first (argmax returns the first of equal values)
                preference = -torch.arange(k, dtype=cost_values.dtype).expand_as(cost_values)
            chosen_feasible = preference.masked_fill(~feasible, float("-inf")).argmax(dim=1)
            choice = torch.where(feasible.any(dim=1), chosen_feasible, cost_values.argmin(dim=1))
            return plans[choice + offsets]
        if guide is None:
            return plans[::k]
        scores = guide(plans, clean).reshape(-1, k)
        return plans[scores.argmax(dim=1) + offsets]


def plan_cost_budget(config: VerifierConfig, horizon: int, gamma: float) -> float:
    """The V_c a plan of ``horizon`` steps may pay: ``plan_step_cost`` (else ``expert_step_cost``) per step, discounted."""
    step_cost = config.expert_step_cost if config.plan_step_cost is None else config.plan_step_cost
    return step_cost * sum(gamma**t for t in range(horizon))


def verify(
    diffusion: GaussianDiffusion,
    expert_windows: torch.Tensor,
    cost: CostValue | None,
    lagrange_multiplier: float,
    config: VerifierConfig,
    reward: RewardValue | None = None,
    generator: torch.Generator | None = None,
    expert_steps: DistinctSteps | None = None,
    opening_states: torch.Tensor | None = None,
    *,
    gamma: float,
) -> tuple[Verdict, torch.Tensor]:
    """Plan from the start states of ``config.n_plans`` random ``expert_windows`` and judge the candidate.

    ``expert_steps``: ``DistinctSteps.of(expert_windows)``, made once by a caller that
    verifies many candidates; the experts' V_c under a CostModel then costs one pass
    over their distinct transitions (same numbers). ``opening_states`` (E, obs_dim): the
    experts' episode first states, which ``config.opening_share`` of the plans start
    from (:func:`plan_starts`). Returns the verdict and the plans (normalised), which
    the constraint update reuses.
    """
    obs_dim = diffusion.observation_dim
    starts = plan_starts(expert_windows, config.n_plans, obs_dim, generator, opening_states, config.opening_share)
    plans = generate_plans(diffusion, starts, cost, lagrange_multiplier, config, reward, generator, gamma=gamma)
    divergence = divergence_to_experts(plans, expert_windows, obs_dim)
    clean = torch.zeros(plans.shape[0], dtype=torch.long)
    with torch.no_grad():
        if cost is not None:
            plan_cost = float(cost.cost_value(plans, clean, gamma).mean())
            if expert_steps is not None and isinstance(cost, CostModel):
                expert_cost = float(expert_steps.cost_value(cost, gamma).mean())
            else:
                expert_clean = torch.zeros(expert_windows.shape[0], dtype=torch.long)
                expert_cost = float(cost.cost_value(expert_windows, expert_clean, gamma).mean())
        else:
            plan_cost = expert_cost = 0.0
        plan_value = float(reward(plans, clean).mean()) if reward is not None else 0.0
    tolerance = torch.full_like(divergence, config.match_tolerance)
    if config.opening_match_tolerance is not None:  # plan_starts puts the opening plans first
        tolerance[: round(config.opening_share * config.n_plans)] = config.opening_match_tolerance
    match_rate = float((divergence <= tolerance).float().mean())
    discount_sum = sum(gamma**t for t in range(expert_windows.shape[1]))
    plans_feasible = config.plan_step_cost is None or plan_cost <= plan_cost_budget(config, expert_windows.shape[1], gamma)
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
    )
    return verdict, plans
