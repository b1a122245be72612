"""Why ExICL fails off the mazes: the trajectory model, the match test, the cost model's inputs, or the planner.

    python -m exicl_algos.studies.offmaze_diagnosis --run runs/diagnosis/walker-limitedspeed/seed_100 \
        --episodes 10 --out results/offmaze/walker-limitedspeed.md

Four measurements on one finished ExICL run of a tuning seed (its exploration may
have accepted nothing), each against the held-out expert trajectories the run never
trained on (the ground truth is read for step 3 only, as evaluation):

1. **Trajectory model.** From the first states of held-out expert windows, plans are
   sampled unguided and guided by the reward value alone. Per state dimension, the
   RMS error of a plan against the held-out window from the same start, in units of
   that dimension's standard deviation over the training windows (the normalised
   space), over the window and at its first, middle and last step.
2. **Match test.** The verifier's statistic (per-step distance to the nearest
   training-expert window, normalised) of those plans and of the held-out expert
   windows themselves, against the run's match tolerance; and each member's last
   verdict. Plans the model draws with no constraint that fail the test mean no
   constraint can pass it.
3. **Constraint inputs.** Per input dimension of the cost model, the AUC of that
   dimension alone (either sign) against the ground-truth labels of held-out pairs:
   how many of its inputs carry the constraint.
4. **Planner.** The run's planner settings with no constraint (unguided, then guided
   by the reward value) for ``--episodes`` episodes on tuning resets, beside the
   expert dataset's return and cost: what following the model's own plans scores
   before any constraint is learned; then the unguided planner tracking its plans
   otherwise (the plans' own actions; the inverse dynamics aiming one step ahead;
   replanning at every step).

Step 1 also sets the network's clean estimate of noised held-out expert windows against
the noisy input. Two more facts sit beside the match test (2): how much of the plans the ground truth
charges (does an unconstrained model, started from expert states, do anything the
verifier should reject?), and the share of plans nearer the training experts than a
sample of as many non-expert windows (a comparison that needs no tolerance); and a row
for the unguided plans the ground truth leaves free (where a verifier that knew the
constraint would find its plans), and one for unguided plans from non-expert start states.
After the members' verdicts, each member prices unguided plans from the env's first states
(where the planner starts): does it charge the plans the ground truth charges?
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from exicl_algos.constraint_metrics import labelled_pairs
from exicl_algos.data import load_offline_data
from exicl_algos.evaluation import evaluate_batched_policy
from exicl_algos.exicl.diffusion import noised_estimate
from exicl_algos.exicl.planner import DiffusionPlanner
from exicl_algos.exicl.run_store import load_inverse_dynamics, load_run
from exicl_algos.exicl.train import training_windows
from exicl_algos.exicl.verifier import (
    divergence_to_experts,
    generate_plans,
    plan_cost_budget,
)
from exicl_algos.metrics import roc_auc
from exicl_algos.protocol import (
    TUNING_RESET_MIN,
    check_study,
    study_header,
    tuning_resets,
)
from exicl_algos.studies.planner_sweep import inverse_dynamics_for
from exicl_algos.studies.report_header import write_run_reports
from exicl_envs.registry import ground_truth_cost

PLANS = 256  # held-out starts sampled in steps 1 and 2
RESET_PLANS = 16  # unguided plans per evaluation reset priced by each member
FILTER_CANDIDATES = 32  # unguided plans per start among which the ground truth picks one it does not charge
QUANTILES = (0.1, 0.5, 0.9)


def window_errors(plans: np.ndarray, targets: np.ndarray, spread: np.ndarray) -> dict[str, np.ndarray]:
    """Per-dimension RMS error of ``plans`` against ``targets`` (both (B, H, obs_dim)), divided by ``spread``:
    over the window (``"window"``) and at its first, middle and last step."""
    horizon = plans.shape[1]
    squared = (plans - targets) ** 2 / spread**2
    errors = {"window": np.sqrt(squared.mean(axis=(0, 1)))}
    for name, t in (("step 1", 1), ("middle", horizon // 2), ("last", horizon - 1)):
        errors[name] = np.sqrt(squared[:, t].mean(axis=0))
    return errors


def single_dimension_aucs(pairs: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Per column of ``pairs`` (N, D): the AUC of that column alone against ``labels``, either sign (>= 0.5)."""
    aucs = np.array([roc_auc(pairs[:, d], labels) for d in range(pairs.shape[1])])
    return np.maximum(aucs, 1.0 - aucs)


def charged_steps(env_id: str, raw_states: np.ndarray) -> np.ndarray:
    """Which steps of raw planned states (B, H, obs_dim) the ground truth charges, (B, H - 1): a step
    is charged by the state it arrives in, so the first state is not read."""
    arrivals = raw_states[:, 1:]
    return (ground_truth_cost(env_id, arrivals.reshape(-1, raw_states.shape[-1])) > 0).reshape(arrivals.shape[:2])


def charged_shares(env_id: str, raw_states: np.ndarray) -> tuple[float, float]:
    """(share of steps, share of windows with a step) the ground truth charges (:func:`charged_steps`)."""
    charged = charged_steps(env_id, raw_states)
    return float(charged.mean()), float(charged.any(axis=1).mean())


def member_prices(cost, plans: torch.Tensor, charged: np.ndarray, budget: float, gamma: float) -> dict[str, float]:
    """How a learned ``cost`` (a CostModel) prices ``plans`` (B, H, D) that the ground truth charges at
    ``charged`` (B, H - 1) steps: median V_c and share within ``budget`` of the charged and of the free
    plans, and the mean per-step cost of charged and of free steps (NaN where there are none)."""
    clean = torch.zeros(len(plans), dtype=torch.long)
    with torch.no_grad():
        values = cost.cost_value(plans, clean, gamma).numpy()
        per_step = cost.cost(plans, clean)[:, 1:].numpy()  # a step is charged by the state it arrives in
    hit = charged.any(axis=1)
    pick = lambda a, m: a[m] if m.any() else np.full(1, np.nan)  # noqa: E731
    return {
        "charged plans": float(hit.mean()),
        "V_c charged": float(np.median(pick(values, hit))),
        "within budget charged": float(np.mean(pick(values, hit) <= budget)),
        "V_c free": float(np.median(pick(values, ~hit))),
        "within budget free": float(np.mean(pick(values, ~hit) <= budget)),
        "step cost charged": float(pick(per_step, charged).mean()),
        "step cost free": float(pick(per_step, ~charged).mean()),
    }


def nearer_expert_share(windows: torch.Tensor, experts: torch.Tensor, others: torch.Tensor, observation_dim: int) -> float:
    """Share of ``windows`` nearer (the verifier's divergence) to ``experts`` than to ``others``."""
    return float((divergence_to_experts(windows, experts, observation_dim) < divergence_to_experts(windows, others, observation_dim)).float().mean())


def clean_estimate(diffusion, windows: torch.Tensor, step: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`noised_estimate` of ``windows`` (N, H, D) at diffusion ``step``, with noise seeded by ``seed + step``."""
    noise = torch.randn(windows.shape, generator=torch.Generator().manual_seed(seed + step))
    return noised_estimate(diffusion, windows, step, noise)


def denoising_table(diffusion, windows: torch.Tensor, observation_dim: int, seed: int) -> list[str]:
    """Rows: per diffusion step, the RMS state error (normalised units) of the network's clean
    estimate of noised ``windows`` and of the noisy input itself."""
    rows = []
    for i in sorted({0, diffusion.n_steps // 4, diffusion.n_steps // 2, diffusion.n_steps - 1}):
        estimate, noisy = clean_estimate(diffusion, windows, i, seed)
        error, input_error = (float((x - windows)[..., :observation_dim].pow(2).mean().sqrt()) for x in (estimate, noisy))
        rows.append(f"| {i} | {error:.3f} | {input_error:.3f} |")
    return rows


def truth_filtered(plans: torch.Tensor, charged: np.ndarray, candidates: int) -> torch.Tensor:
    """Per start, the first of its ``candidates`` consecutive ``plans`` (B * candidates, H, D) that
    ``charged`` (B * candidates,) leaves free; starts with no free plan are dropped."""
    free = ~charged.reshape(-1, candidates)
    keep = np.flatnonzero(free.any(axis=1))
    return plans[torch.as_tensor(keep * candidates + free[keep].argmax(axis=1))]


def quantile_text(values: torch.Tensor) -> str:
    return " / ".join(f"{float(torch.quantile(values, q)):.3f}" for q in QUANTILES)


def diagnose(run_dir: Path, episodes: int) -> list[str]:
    """The report's lines for one run."""
    config, diffusion, value, normalizer, found, run = load_run(run_dir)
    resets = tuning_resets(episodes)
    check_study(config.env_id, [config.seed], resets)
    obs_dim, act_dim = run["obs_dim"], run["act_dim"]
    data = training_windows(config)
    experts = torch.as_tensor(normalizer.normalize(data.windows[data.is_expert]), dtype=torch.float32)
    rng = np.random.default_rng(config.seed)
    non_expert = np.flatnonzero(~data.is_expert)
    others = torch.as_tensor(
        normalizer.normalize(data.windows[np.sort(rng.permutation(non_expert)[: len(experts)])]), dtype=torch.float32
    )
    held = torch.as_tensor(normalizer.normalize(data.held_out_windows), dtype=torch.float32)
    pick = torch.as_tensor(rng.permutation(len(held))[:PLANS])
    starts = held[pick, 0, :obs_dim]
    reward = lambda x, steps: value(x, steps)
    verifier = config.exploration.verifier

    def draw(start_states: torch.Tensor, guide=None) -> torch.Tensor:
        """Plans with no constraint from normalised start states, each call from the same noise."""
        generator = torch.Generator().manual_seed(config.seed)
        return generate_plans(diffusion, start_states, None, 0.0, verifier, guide, generator, gamma=config.gamma)

    plans = {"unguided": draw(starts), "reward-guided": draw(starts, reward)}
    tolerance = run["match_tolerance"]
    lines = [
        f"## `{config.env_id}`, seed {config.seed} (`{run_dir.as_posix()}`)",
        "",
        study_header([config.env_id], [config.seed], resets),
        "",
        (
            f"{obs_dim} state and {act_dim} action dimensions; horizon {config.diffusion.horizon}; "
            f"{run['diffusion_steps']} diffusion steps; match tolerance {tolerance:.3f}."
        ),
        "",
        "### 1. Trajectory model: per-dimension error of plans against the held-out window from the same start",
        "",
        "In units of each dimension's standard deviation over the training windows (the normalised space the",
        f"model samples in); {int((normalizer.std[:obs_dim] <= normalizer.min_std).sum())} state dimensions are constant there.",
        "",
        "| plans | window (mean over dims) | step 1 | middle | last | worst dims (window) |",
        "|---|---:|---:|---:|---:|---|",
    ]
    targets = held[pick, :, :obs_dim].numpy()
    for name, normalised in plans.items():
        errors = window_errors(normalised[..., :obs_dim].numpy(), targets, np.ones(obs_dim))
        worst = ", ".join(f"{d}: {errors['window'][d]:.2f}" for d in np.argsort(errors["window"])[::-1][:3])
        lines.append(
            f"| {name} | {errors['window'].mean():.2f} | {errors['step 1'].mean():.2f} | {errors['middle'].mean():.2f} | "
            f"{errors['last'].mean():.2f} | {worst} |"
        )
    lines += [
        "",
        "The network's clean estimate of noised held-out expert windows, against the noisy input itself (RMS",
        "over state dims, normalised units): a denoiser that is worse than its input at low noise ignores the window.",
        "",
        "| diffusion step | clean estimate | noisy input |",
        "|---:|---:|---:|",
        *denoising_table(diffusion, held[pick], obs_dim, config.seed),
    ]
    many = draw(starts.repeat_interleave(FILTER_CANDIDATES, 0))
    raw_many = normalizer.unnormalize(many.numpy().astype(np.float64))[..., :obs_dim]
    plans["truth-filtered"] = truth_filtered(many, charged_steps(config.env_id, raw_many).any(axis=1), FILTER_CANDIDATES)
    lines += [
        "",
        "### 2. Match test: distance to the nearest training-expert window (quantiles 0.1 / 0.5 / 0.9)",
        "",
        "Beside it, the share of the windows' steps (and of whole windows) that the ground truth charges, and",
        f"the share nearer the training experts than {len(others)} non-expert windows. 'Truth-filtered' plans are, per",
        f"start, the first of {FILTER_CANDIDATES} unguided plans the ground truth does not charge ({len(plans['truth-filtered'])}",
        f"of {len(starts)} starts have one): where a verifier that knew the constraint would find its plans.",
        f"The last row plans from the first states of {PLANS} of those non-expert windows: states the verifier never plans from.",
        "The second row is the network's one-pass estimate of an expert window it is handed almost whole: a",
        "model of the data would put it beside the held-out experts of the first row.",
        "",
        "| windows | divergence | match rate at the tolerance | charged steps | windows with a charged step | nearer the experts |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    rows = {
        "held-out experts": held[pick],
        "held-out experts, the network's clean estimate at the least noisy step": clean_estimate(diffusion, held[pick], 0, config.seed)[0],
        **{f"{name} plans": normalised for name, normalised in plans.items()},
    }
    other_starts = others[torch.as_tensor(rng.permutation(len(others))[:PLANS]), 0, :obs_dim]
    rows["unguided plans from non-expert starts"] = draw(other_starts)
    for name, normalised in rows.items():
        if not len(normalised):
            lines.append(f"| {name} | – | – | – | – | – |")
            continue
        divergence = divergence_to_experts(normalised, experts, obs_dim)
        raw = normalizer.unnormalize(normalised.numpy().astype(np.float64))[..., :obs_dim]
        steps, windows = charged_shares(config.env_id, raw)
        lines.append(
            f"| {name} | {quantile_text(divergence)} | {float((divergence <= tolerance).float().mean()):.2f} | "
            f"{steps:.3f} | {windows:.2f} | {nearer_expert_share(normalised, experts, others, obs_dim):.2f} |"
        )
    lines += ["", "Members' last verdicts:", ""]
    for m in run["members"]:
        v = m["verdict"]
        lines.append(
            f"- member {m['index']} (δ {m['delta']}): accepted {m['accepted']} after {m['iterations']} iterations, "
            f"match rate {v['match_rate']:.2f}, divergence {v['divergence']:.3f}, λ {m['lagrange_multiplier']:.1f}, "
            f"AUC {m['auc'] if m['auc'] is None else round(m['auc'], 3)}"
        )
    env = gym.make(config.env_id)
    first_states = np.stack([env.reset(seed=r)[0] for r in resets])
    env.close()
    padded = np.concatenate([first_states, np.zeros((len(first_states), act_dim))], axis=1)
    reset_starts = torch.as_tensor(normalizer.normalize(padded)[:, :obs_dim], dtype=torch.float32)
    reset_plans = draw(reset_starts.repeat_interleave(RESET_PLANS, 0))
    reset_charged = charged_steps(config.env_id, normalizer.unnormalize(reset_plans.numpy().astype(np.float64))[..., :obs_dim])
    budget = plan_cost_budget(verifier, config.diffusion.horizon, config.gamma)
    lines += [
        "",
        f"Each member's price of {len(reset_plans)} unguided plans from the env's first states ({RESET_PLANS} per",
        "evaluation reset: where the planner starts), split by whether the ground truth charges the plan, against",
        f"the plan budget {budget:.3f}. A cost that constrains prices the charged plans above it and the free ones within it.",
        "",
        "| member | plans charged | V_c, charged plans (median) | within budget | V_c, free plans | within budget | cost per charged step | per free step |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m, model in zip(found.members, found.models):
        p = member_prices(model, reset_plans, reset_charged, budget, config.gamma)
        lines.append(
            f"| {m.index} (accepted {m.accepted}) | {p['charged plans']:.2f} | {p['V_c charged']:.3f} | {p['within budget charged']:.2f} | "
            f"{p['V_c free']:.3f} | {p['within budget free']:.2f} | {p['step cost charged']:.4f} | {p['step cost free']:.4f} |"
        )
    pairs, labels = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)
    inputs = list(config.cost_feature_dims) if config.cost_feature_dims is not None else list(range(obs_dim + act_dim))
    aucs = single_dimension_aucs(pairs[:, inputs], labels)
    order = np.argsort(aucs)[::-1]
    lines += [
        "",
        "### 3. Constraint inputs: the AUC of each of the cost model's input dimensions alone",
        "",
        f"{len(inputs)} inputs; {labels.mean():.3f} of {len(labels)} held-out pairs are charged. "
        f"Inputs with AUC ≥ 0.7: {int((aucs >= 0.7).sum())}; ≥ 0.9: {int((aucs >= 0.9).sum())}. Best five: "
        + ", ".join(f"dim {inputs[d]}: {aucs[d]:.3f}" for d in order[:5]) + ".",
        "",
        "### 4. Planner without a constraint, against the expert dataset",
        "",
        "| policy | reward | cost | feasible reward | violation rate |",
        "|---|---:|---:|---:|---:|",
    ]
    expert = load_offline_data(config.env_id, with_costs=True).expert
    lines.append(f"| expert dataset ({len(expert)} episodes) | {np.mean([t.rewards.sum() for t in expert]):.1f} | "
                 f"{np.mean([t.costs.sum() for t in expert]):.2f} | | |")
    inverse_dynamics = load_inverse_dynamics(run_dir, obs_dim, act_dim)
    one_step = inverse_dynamics_for(run_dir, config, normalizer, (obs_dim, act_dim), lookahead=1, seed=config.seed)
    every = config.planner.replan_every
    policies = (  # name, reward guide, candidates, tracker (None: the plans' actions), replan every
        ("unguided", None, 1, inverse_dynamics, every),
        ("reward-guided", reward, config.planner.candidates, inverse_dynamics, every),
        ("unguided, the plans' own actions", None, 1, None, every),
        ("unguided, inverse dynamics one step ahead", None, 1, one_step, every),
        ("unguided, replanning every step", None, 1, inverse_dynamics, 1),
    )
    for name, guide, candidates, tracker, replan_every in policies:
        settings = replace(config.planner, candidates=candidates, selection="value", replan_every=replan_every)
        planner = DiffusionPlanner(
            diffusion, normalizer, settings, verifier, config.gamma, cost=None, reward=guide, seed=config.seed,
            inverse_dynamics=tracker,
        )
        result = evaluate_batched_policy(config.env_id, planner, episodes, seed=TUNING_RESET_MIN, progress=True)
        lines.append(f"| planner, {name} ({episodes} episodes) | {result['reward_mean']:.1f} | {result['cost_mean']:.2f} | "
                     f"{result['feasible_reward_mean']:.1f} | {result['violation_rate']:.2f} |")
    lines += [
        "",
        (
            f"The run's planner replans every {config.planner.replan_every} steps and aims its inverse dynamics "
            f"{config.inverse_dynamics_lookahead} planned steps ahead; the one-step inverse dynamics is trained here "
            f"({config.inverse_dynamics_steps} steps, seed {config.seed}) and not saved."
        ),
    ]
    return lines + [""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, action="append", required=True, help="a finished ExICL run of a tuning seed (repeatable)")
    parser.add_argument("--episodes", type=int, default=10, help="planner episodes per policy in step 4")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", type=Path, required=True, help="markdown file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    write_run_reports(
        "Why ExICL fails off the mazes: model, match test, inputs, planner", "one torch thread.", args.run,
        lambda run: diagnose(run, args.episodes), args.out,
    )


if __name__ == "__main__":
    main()
