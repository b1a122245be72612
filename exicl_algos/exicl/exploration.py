"""Exploratory constraint learning (paper Algorithm 1) on top of the verifier.

    for delta in deltas (increasing):
        Z_delta = {}
        for round m = 1..M:
            phi_m <- copy of phi_delta
            repeat until the verifier accepts phi_m (or max_iterations):
                plans <- guided generation under c = -log phi_m, lambda      (verify)
                lambda <- max(0, lambda + lr * (V_c(plans) - epsilon))
                phi_m <- constraint update on experts and the plans, with psi(delta, Z_delta)
            Z_delta <- Z_delta + {phi_m}
        Z <- Z + Z_delta;  phi_delta <- phi_M

Departures (why: docs/exicl.md): acceptance needs ``consecutive_passes`` verdicts in a
row and at least ``min_iterations`` loops; the plan buffer keeps the latest
``plan_buffer`` plans; psi may compare with every accepted member (``diversity_set``);
phi may first be fitted to the offline data (:func:`warm_start`); a round that never
passes is kept in the set as not accepted and stays out of Z.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import torch
from tqdm import tqdm

from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig, support_weights, update_constraint
from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.diffusion import GaussianDiffusion
from exicl_algos.exicl.feasible_set import FeasibleSet, Member
from exicl_algos.exicl.verifier import DistinctSteps, RewardValue, VerifierConfig, verify


DIVERSITY_SETS = ("delta", "all")


@dataclass(frozen=True)
class ExplorationConfig:
    """The outer loop of ExICL."""

    deltas: tuple[float, ...] = (0.0, 0.05, 0.2)  # exploration coefficients, increasing
    rounds: int = 1  # M: constraints sought per delta
    diversity_set: str = "delta"  # psi compares with "delta": this delta's earlier rounds (Algorithm 1's Z^delta); "all": every accepted member (Z)
    max_iterations: int = 40  # generate -> lambda -> phi loops per round before giving up
    min_iterations: int = 1  # loops per round before an accepted verdict may end it
    consecutive_passes: int = 2  # accepted verdicts in a row needed to accept
    lambda_init: float = 1.0  # initial Lagrange multiplier
    lambda_lr: float = 0.1  # its dual ascent step
    plan_cost_limit: float = 0.1  # epsilon of that ascent: the mean V_c of plans lambda aims at
    plan_buffer: int = 2048  # most recent plans the constraint update learns from
    support_tolerance: float = 0.3  # plan steps within this normalised distance of an expert transition are "supported" (no evidence)
    plan_support_tolerance: float | None = None  # the same for the loop's plans (None: support_tolerance; the warm start keeps support_tolerance)
    support_points: int = 20_000  # expert transitions the support test compares against (subsampled)
    support_dims: tuple[int, ...] | None = None  # measure support on these dims of x_t only (None: all of them)
    match_quantile: float | None = None  # set the verifier's match_tolerance to this quantile of held-out experts' divergence (None: as given)
    learning_rate: float = 1e-2  # Adam step size of phi in the loop
    warm_start_steps: int = 0  # gradient steps fitting phi to experts against the offline non-expert windows first (0: off)
    warm_start_learning_rate: float = 1e-3  # Adam step size of that fit
    expert_opening_share: float = 0.0  # share of the expert windows phi's updates draw from the experts' episode openings (windows starting in their first horizon steps; 0: uniform)
    update: ConstraintUpdateConfig = field(default_factory=ConstraintUpdateConfig)  # the constraint update
    verifier: VerifierConfig = field(default_factory=VerifierConfig)  # the acceptance test

    def __post_init__(self) -> None:
        if not 1 <= self.min_iterations <= self.max_iterations:
            raise ValueError(f"min_iterations must be in [1, max_iterations={self.max_iterations}], got {self.min_iterations}")
        if self.diversity_set not in DIVERSITY_SETS:
            raise ValueError(f"diversity_set must be one of {DIVERSITY_SETS}, got {self.diversity_set!r}")
        if not 0.0 <= self.expert_opening_share < 1.0:
            raise ValueError(f"expert_opening_share must be in [0, 1), got {self.expert_opening_share}")
        if self.plan_support_tolerance is not None and not self.plan_support_tolerance > 0:
            raise ValueError(f"plan_support_tolerance must be > 0 or None, got {self.plan_support_tolerance}")

    def plan_tolerance(self) -> float:
        """The support tolerance the loop weighs its generated plans at."""
        return self.support_tolerance if self.plan_support_tolerance is None else self.plan_support_tolerance


def with_openings(expert_windows: torch.Tensor, opening_windows: torch.Tensor | None, share: float) -> torch.Tensor:
    """``expert_windows`` (N, H, D) and copies of ``opening_windows`` (the experts' episode openings)
    appended, so that a uniform draw picks an opening about ``share`` of the time (0: the experts as they are)."""
    if share == 0.0:
        return expert_windows
    if opening_windows is None or not len(opening_windows):
        raise ValueError("expert_opening_share > 0 needs the experts' opening windows")
    copies = max(1, round(share / (1.0 - share) * len(expert_windows) / len(opening_windows)))
    return torch.cat([expert_windows, opening_windows.repeat(copies, 1, 1)])


def support_reference(expert_windows: torch.Tensor, support_points: int) -> torch.Tensor:
    """The expert steps the support test compares against: at most ``support_points`` of
    them, a fixed subsample (the test is a nearest-neighbour search of every plan step
    against these, so its cost grows with their number)."""
    expert_steps = expert_windows.reshape(-1, expert_windows.shape[-1])
    if expert_steps.shape[0] > support_points:
        pick = torch.randperm(expert_steps.shape[0], generator=torch.Generator().manual_seed(0))[:support_points]
        expert_steps = expert_steps[pick]
    return expert_steps


def warm_start(
    phi: CostModel,
    expert_windows: torch.Tensor,
    offline_windows: torch.Tensor,
    expert_steps: torch.Tensor,
    support_dims: torch.Tensor | None,
    alphas_cumprod: torch.Tensor,
    config: ExplorationConfig,
    generator: torch.Generator | None = None,
    *,
    gamma: float,
) -> dict:
    """Fit ``phi`` (in place) to the experts against the offline non-expert windows, as if
    those were plans: the same update (delta = 0) and support weights, for
    ``config.warm_start_steps`` steps. Algorithm 1 then starts from this phi.

    Reward-seeking plans show few violations, the offline violating and random data
    many (docs/exicl.md, "Warm start"). Returns the fit's figures.
    """
    started = time.time()
    flat = offline_windows.reshape(-1, offline_windows.shape[-1])
    weights = support_weights(flat, expert_steps, config.support_tolerance, dims=support_dims)
    optimizer = torch.optim.Adam(phi.parameters(), lr=config.warm_start_learning_rate)
    stats = update_constraint(
        phi,
        optimizer,
        expert_windows,
        offline_windows,
        weights.reshape(offline_windows.shape[:2]),
        alphas_cumprod,
        replace(config.update, delta=0.0, update_steps=config.warm_start_steps),
        generator=generator,
        gamma=gamma,
    )
    return {
        "steps": config.warm_start_steps,
        "windows": int(len(offline_windows)),
        "unsupported_share": round(float((weights > 0).float().mean()), 4),  # of the offline steps
        "mean_loss": round(stats.loss, 4),
        "mean_expert_cost_value": round(stats.expert_cost_value, 4),  # V_c of clean expert windows, over the fit
        "wall_clock_s": round(time.time() - started, 2),
    }


def explore(
    diffusion: GaussianDiffusion,
    expert_windows: torch.Tensor,
    initial_cost: CostModel,
    config: ExplorationConfig,
    reward: RewardValue | None = None,
    probe_windows: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    progress: bool = True,
    on_member: Callable[[Member, CostModel], None] | None = None,
    offline_windows: torch.Tensor | None = None,
    score_warm_start: Callable[[CostModel], float] | None = None,
    opening_states: torch.Tensor | None = None,
    opening_windows: torch.Tensor | None = None,
    *,
    gamma: float,
) -> FeasibleSet:
    """Run Algorithm 1 and return the feasible set.

    ``expert_windows``: normalised (N, H, D). ``initial_cost`` is phi^delta for the
    first delta (copied, never modified). ``probe_windows`` (default: the experts)
    are where each member's sparsity is measured. ``on_member`` is called after each
    round (checkpointing, AUC). ``offline_windows``: the normalised non-expert training windows, needed when
    ``config.warm_start_steps`` > 0 (see :func:`warm_start`). ``score_warm_start``: an
    evaluation-only score of the warm-started phi (``run_exicl``: its AUC), recorded
    with the fit's figures. ``opening_states``: the experts' normalised episode first
    states, needed when ``config.verifier.opening_share`` > 0. ``opening_windows``: the expert
    windows that start in an episode's first horizon steps, needed when ``config.expert_opening_share``
    > 0. ``gamma``: the discount of V_c.
    """
    if list(config.deltas) != sorted(config.deltas):
        raise ValueError(f"deltas must increase, got {config.deltas}")
    plan_tolerance = config.plan_tolerance()
    probe = expert_windows if probe_windows is None else probe_windows
    expert_steps = support_reference(expert_windows, config.support_points)
    support_dims = None
    if config.support_dims is not None:
        support_dims = torch.as_tensor(config.support_dims, dtype=torch.long)
        if not len(support_dims) or support_dims.min() < 0 or support_dims.max() >= expert_windows.shape[-1]:
            raise ValueError(f"support_dims {config.support_dims} outside 0..{expert_windows.shape[-1] - 1}")
    alphas_cumprod = diffusion.alphas_cumprod
    found = FeasibleSet()
    distinct_expert_steps = DistinctSteps.of(expert_windows)  # the experts' V_c, once per transition
    # The experts phi's updates learn from: with their openings weighted up, phi learns where the planner starts.
    update_experts = with_openings(expert_windows, opening_windows, config.expert_opening_share)
    phi_delta = copy.deepcopy(initial_cost)
    if config.warm_start_steps > 0:
        if offline_windows is None or len(offline_windows) == 0:
            raise ValueError("warm_start_steps > 0 needs the offline non-expert windows (offline_windows)")
        found.meta["warm_start"] = warm_start(
            phi_delta, update_experts, offline_windows, expert_steps, support_dims, alphas_cumprod, config, generator,
            gamma=gamma,
        )
        if score_warm_start is not None:
            found.meta["warm_start"]["auc"] = round(float(score_warm_start(phi_delta)), 4)
        if progress:
            tqdm.write(f"warm start: {found.meta['warm_start']}")
    lam = config.lambda_init
    total_rounds = len(config.deltas) * config.rounds
    bar = tqdm(total=total_rounds, desc="ExICL exploration", unit="round", disable=not progress)
    z_all: list[CostModel] = []  # Z, every accepted member so far
    for delta in config.deltas:
        z_delta: list[CostModel] = []
        update_config = replace(config.update, delta=delta)
        for m in range(config.rounds):
            started = time.time()
            phi = copy.deepcopy(phi_delta)
            optimizer = torch.optim.Adam(phi.parameters(), lr=config.learning_rate)
            buffer = weights = None  # D_P, the most recent plans, and their support weights
            passes, verdict, iterations = 0, None, 0
            verification_s: list[float] = []  # wall-clock of each verification (an efficiency figure)
            for iterations in range(1, config.max_iterations + 1):
                verifying = time.perf_counter()
                verdict, plans = verify(
                    diffusion, expert_windows, phi, lam, config.verifier, reward, generator, distinct_expert_steps,
                    opening_states, gamma=gamma,
                )
                verification_s.append(time.perf_counter() - verifying)
                passes = passes + 1 if verdict.accepted else 0
                bar.set_postfix(delta=delta, it=iterations, match=f"{verdict.match_rate:.2f}", lam=f"{lam:.2f}")
                if passes >= config.consecutive_passes and iterations >= config.min_iterations:
                    break
                # A plan's support weights depend on the plan alone: only the new plans are scored.
                new_weights = support_weights(
                    plans.reshape(-1, plans.shape[-1]), expert_steps, plan_tolerance, dims=support_dims
                ).reshape(plans.shape[:2])
                buffer = (plans if buffer is None else torch.cat([buffer, plans]))[-config.plan_buffer :]
                weights = (new_weights if weights is None else torch.cat([weights, new_weights]))[-config.plan_buffer :]
                lam = max(0.0, lam + config.lambda_lr * (verdict.plan_cost - config.plan_cost_limit))
                earlier = z_delta if config.diversity_set == "delta" else z_all
                update_constraint(
                    phi, optimizer, update_experts, buffer, weights, alphas_cumprod, update_config, earlier, generator,
                    gamma=gamma,
                )
            accepted = passes >= config.consecutive_passes
            with torch.no_grad():
                if probe_windows is None:  # the experts: phi once per distinct transition
                    probe_phi = distinct_expert_steps.feasibility(phi)
                else:
                    probe_phi = phi.feasibility(probe, torch.zeros(probe.shape[0], dtype=torch.long))
                sparsity = float((1.0 - probe_phi).mean())
            member = Member(
                index=len(found),
                delta=float(delta),
                round=m,
                accepted=accepted,
                iterations=iterations,
                lagrange_multiplier=float(lam),
                verdict=verdict.as_dict(),
                sparsity=sparsity,
                extra={
                    "wall_clock_s": round(time.time() - started, 2),
                    "verification_s": round(sum(verification_s) / len(verification_s), 3),
                },
            )
            phi.eval()
            found.add(member, phi)
            if accepted:
                z_delta.append(phi)
                z_all.append(phi)
            if on_member is not None:
                on_member(member, phi)
            bar.update(1)
        if z_delta:
            phi_delta = z_delta[-1]
    bar.close()
    return found
