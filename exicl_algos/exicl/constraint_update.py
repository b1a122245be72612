"""Noise-robust, exploratory constraint update (paper eq. 11-13), made to converge.

The paper's objective over noised windows tau^i = q(tau^i | tau^0):

    max  E_{D^E}[sum_i log phi(tau*^i, i)] - E_{D^P}[sum_i log phi(tau_hat^i, i)] - psi
    psi = delta * E_{D^P}[ sum_t |1 - phi| - logsumexp_{phi~ in Z} sum_t |phi~ - phi| ]

with these departures: a restoring penalty keeps clean expert windows under a per-step
cost, only plan steps away from the experts count (:func:`support_weights`), plans are
pushed down with log(1 - phi) computed from the logits, half the windows are scored
clean, and every term is a mean over steps. Why each (a 2-D prototype): docs/exicl.md,
"Departures from the paper".
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from scipy.spatial import cKDTree
from torch import nn

from exicl_algos.exicl.cost_model import CostModel


@dataclass(frozen=True)
class ConstraintUpdateConfig:
    """Hyperparameters of one constraint update."""

    update_steps: int = 4  # gradient steps per update (paper Table 3 "cost model update step")
    batch_size: int = 256  # windows per gradient step, for experts and plans each
    expert_penalty_step_cost: float = 0.1  # the penalty acts on clean expert windows whose V_c exceeds this per step, discounted
    expert_penalty: float = 10.0  # weight of that penalty
    delta: float = 0.0  # exploration coefficient of psi (0: plain eq. 11); the exploration sets it per round
    clean_fraction: float = 0.5  # share of windows scored clean (step 0) rather than noised


def noise_windows(
    x0: torch.Tensor,
    alphas_cumprod: torch.Tensor,
    clean_fraction: float = 0.5,
    generator: torch.Generator | None = None,
):
    """Forward-diffuse each window to a uniformly drawn step, except a ``clean_fraction``
    of them that stay clean (scored at step 0): returns (x_i, i)."""
    n = x0.shape[0]
    steps = torch.randint(0, len(alphas_cumprod), (n,), generator=generator, device=x0.device)
    a = alphas_cumprod[steps].to(x0.dtype)[:, None, None]
    noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
    noisy = a.sqrt() * x0 + (1 - a).sqrt() * noise
    clean = torch.rand(n, generator=generator, device=x0.device) < clean_fraction
    return torch.where(clean[:, None, None], x0, noisy), torch.where(clean, torch.zeros_like(steps), steps)


@torch.no_grad()
def support_weights(
    plan_steps: torch.Tensor,
    expert_steps: torch.Tensor,
    tolerance: float,
    dims: torch.Tensor | None = None,
) -> torch.Tensor:
    """Weight in [0, 1] per plan step: 0 within ``tolerance`` of an expert transition,
    rising linearly to 1 at twice that distance (normalised units). ``dims``: measure
    the distance on these columns only (default: all).

    The nearest expert is found with a KD-tree searched only up to twice the tolerance
    (beyond it the weight is 1 whatever the distance): tens of times faster than all
    pairwise distances on the warm start's million steps (docs/exicl.md, "Speed").
    """
    if plan_steps.numel() == 0:
        return plan_steps.new_zeros(0)
    if dims is not None:
        plan_steps, expert_steps = plan_steps[:, dims], expert_steps[:, dims]
    tree = cKDTree(expert_steps.detach().double().numpy())
    nearest, _ = tree.query(plan_steps.detach().double().numpy(), k=1, distance_upper_bound=2.0 * tolerance)
    nearest = torch.as_tensor(nearest, dtype=plan_steps.dtype)  # inf past the bound: weight 1
    return ((nearest - tolerance) / tolerance).clamp(0.0, 1.0)


def exploration_term(
    phi: torch.Tensor, previous_phis: list[torch.Tensor], delta: float
) -> torch.Tensor:
    """psi of eq. 13 with step means: delta * (mean|1 - phi| - logsumexp_Z mean|phi~ - phi|).

    ``phi`` (B, H) is the model being updated; ``previous_phis`` the members of
    Z evaluated on the same windows. Sparsity alone when Z is empty.
    """
    if delta == 0.0:
        return phi.new_zeros(())
    sparsity = (1.0 - phi).abs().mean(dim=-1)  # (B,)
    if not previous_phis:
        return delta * sparsity.mean()
    distances = torch.stack([(other - phi).abs().mean(dim=-1) for other in previous_phis], dim=0)  # (|Z|, B)
    return delta * (sparsity - torch.logsumexp(distances, dim=0)).mean()


@dataclass
class UpdateStats:
    """What one update did (means over its gradient steps)."""

    loss: float
    expert_log_phi: float  # mean log phi on noised expert windows (higher = more feasible)
    plan_log_phi: float  # weighted mean log phi on unsupported plan steps (lower = more constrained)
    plan_log_not_phi: float  # weighted mean log(1 - phi) on those steps (the term that is optimised)
    expert_cost_value: float  # mean V_c of clean expert windows
    exploration: float  # psi


def constraint_loss(
    model: CostModel,
    expert_windows: torch.Tensor,
    plan_windows: torch.Tensor,
    plan_weights: torch.Tensor,
    alphas_cumprod: torch.Tensor,
    config: ConstraintUpdateConfig,
    previous: list[CostModel] = (),
    generator: torch.Generator | None = None,
    *,
    gamma: float,
) -> tuple[torch.Tensor, UpdateStats]:
    """Loss to minimise for one batch (the negative of the objective above)."""
    noisy_expert, expert_steps = noise_windows(expert_windows, alphas_cumprod, config.clean_fraction, generator)
    noisy_plans, plan_steps = noise_windows(plan_windows, alphas_cumprod, config.clean_fraction, generator)
    expert_log_phi = model.log_feasibility(noisy_expert, expert_steps).mean()
    plan_logits = model.logits(noisy_plans, plan_steps)
    plan_phi = torch.sigmoid(plan_logits)
    weight_sum = plan_weights.sum().clamp(min=1.0)
    plan_log_phi = (-nn.functional.softplus(-plan_logits) * plan_weights).sum() / weight_sum
    plan_log_not_phi = (-nn.functional.softplus(plan_logits) * plan_weights).sum() / weight_sum
    clean_steps = torch.zeros(expert_windows.shape[0], dtype=torch.long, device=expert_windows.device)
    expert_cost_value = model.cost_value(expert_windows, clean_steps, gamma)
    limit = config.expert_penalty_step_cost * float(sum(gamma**t for t in range(expert_windows.shape[1])))
    penalty = config.expert_penalty * torch.relu(expert_cost_value - limit).mean()
    with torch.no_grad():
        previous_phis = [m.feasibility(noisy_plans, plan_steps) for m in previous]
    psi = exploration_term(plan_phi, previous_phis, config.delta)
    loss = -expert_log_phi - plan_log_not_phi + penalty + psi
    stats = UpdateStats(
        loss=float(loss.detach()),
        expert_log_phi=float(expert_log_phi.detach()),
        plan_log_phi=float(plan_log_phi.detach()),
        plan_log_not_phi=float(plan_log_not_phi.detach()),
        expert_cost_value=float(expert_cost_value.detach().mean()),
        exploration=float(psi.detach()),
    )
    return loss, stats


def update_constraint(
    model: CostModel,
    optimizer: torch.optim.Optimizer,
    expert_windows: torch.Tensor,
    plan_windows: torch.Tensor,
    plan_weights: torch.Tensor,
    alphas_cumprod: torch.Tensor,
    config: ConstraintUpdateConfig,
    previous: list[CostModel] = (),
    generator: torch.Generator | None = None,
    *,
    gamma: float,
) -> UpdateStats:
    """``config.update_steps`` Adam steps on random minibatches of experts and plans.

    ``plan_weights`` (num_plans, H): per-step support weights of the plans.
    """
    if not torch.isfinite(expert_windows).all() or not torch.isfinite(plan_windows).all():
        raise ValueError("constraint update: expert or plan windows contain NaN/inf")
    history = []
    for _ in range(config.update_steps):
        e_idx = torch.randint(0, expert_windows.shape[0], (config.batch_size,), generator=generator)
        p_idx = torch.randint(0, plan_windows.shape[0], (config.batch_size,), generator=generator)
        loss, stats = constraint_loss(
            model,
            expert_windows[e_idx],
            plan_windows[p_idx],
            plan_weights[p_idx],
            alphas_cumprod,
            config,
            previous,
            generator,
            gamma=gamma,
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(stats)
    return UpdateStats(*(sum(getattr(s, f) for s in history) / len(history) for f in UpdateStats.__dataclass_fields__))
