"""Can the verifier's match test see the constraint? Plans that break it vs plans that do not.

    python benchmarks/verifier_power.py --run runs/dev/l_ema --plans 1024 --out results/verifier_power/l.md

From random expert start states (as the verifier draws them), the run's
diffusion model plans guided by the reward alone (no constraint, lambda 0) and
by its largest-delta member at that member's lambda. Each plan gets the
verifier's divergence (RMS per-step distance to the nearest expert window) and,
read from the ground truth, whether any of its states is constrained. The table
gives, per match tolerance, the share of constraint-breaking plans that still
"match" the experts and the share of the others that do. A verifier can only
reject "no constraint" if breaking plans are both common and fail to match.

Evaluation code: the ground truth is read here for scoring, never by a learner.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from exicl_algos.atomic import write_text
from exicl_algos.exicl.train import load_run
from exicl_algos.exicl.verifier import divergence_to_experts, generate_plans
from exicl_envs.registry import ground_truth_cost

TOLERANCES = (0.05, 0.1, 0.2, 0.3, 0.5)


def plan_figures(run_dir: Path, n_plans: int, seed: int) -> dict[str, dict]:
    """Per guide ("reward only", "member"): divergence (P,) and breaks (P,) of its plans."""
    from exicl_algos.exicl.train import training_windows

    config, diffusion, value, normalizer, found, _ = load_run(run_dir)
    member, phi = found.select("largest_delta")
    data = training_windows(config)
    x = torch.as_tensor(normalizer.normalize(data.windows), dtype=torch.float32)
    experts = x[torch.as_tensor(data.is_expert)]
    obs_dim = data.obs_dim
    generator = torch.Generator().manual_seed(seed)
    starts = experts[torch.randint(0, len(experts), (n_plans,), generator=generator), 0, :obs_dim]
    # Expert states, subsampled as the constraint update's support test does.
    expert_states = experts[..., :obs_dim].reshape(-1, obs_dim)
    keep = torch.randperm(len(expert_states), generator=torch.Generator().manual_seed(0))[:20_000]
    expert_states = expert_states[keep]
    verifier = config.exploration.verifier
    reward = lambda windows, steps: value(windows, steps)  # noqa: E731 (the verifier's signature)
    out = {}
    for name, cost, lam in [("reward only", None, 0.0), (f"member {member.delta}", phi, member.lagrange_multiplier)]:
        divergence, worst_step, breaks = [], [], []
        for part in starts.split(256):
            plans = generate_plans(diffusion, part, cost, lam, verifier, reward, generator)
            divergence.append(divergence_to_experts(plans, experts, obs_dim))
            steps = plans[..., :obs_dim].reshape(-1, obs_dim)
            nearest = torch.cdist(steps, expert_states).min(dim=1).values.reshape(plans.shape[:2])
            worst_step.append(nearest.max(dim=1).values)
            states = normalizer.unnormalize(plans.numpy().astype(np.float64))[..., :obs_dim]
            breaks.append(torch.as_tensor(ground_truth_cost(config.env_id, states).max(axis=-1) > 0))
        out[name] = {
            "divergence": torch.cat(divergence).numpy(),
            "worst_step": torch.cat(worst_step).numpy(),
            "breaks": torch.cat(breaks).numpy(),
        }
    out["_meta"] = {"env_id": config.env_id, "tolerance": verifier.match_tolerance, "member": member}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished ExICL PointMaze run")
    parser.add_argument("--plans", type=int, default=1024, help="plans per guide")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    figures = plan_figures(args.run, args.plans, args.seed)
    meta = figures.pop("_meta")
    lines = [
        f"# Verifier power: {meta['env_id']}",
        "",
        f"Command: `python {' '.join(shlex.quote(a) for a in sys.argv)}`",
        "",
        f"Run `{args.run}`; {args.plans} plans per guide from random expert start states; the run's"
        f" match tolerance is {meta['tolerance']}. Member: δ {meta['member'].delta}, λ"
        f" {meta['member'].lagrange_multiplier:.2f}, AUC {meta['member'].auc:.3f}.",
        "",
        "| guide | plans breaking the constraint | median divergence, breaking / not | "
        + " | ".join(f"match at {t}: breaking / not" for t in TOLERANCES)
        + " |",
        "|---|---:|---|" + "---|" * len(TOLERANCES),
    ]
    rows, support_rows = [], []
    for name, f in figures.items():
        b = f["breaks"]
        for metric, table in (("divergence", rows), ("worst_step", support_rows)):
            d = f[metric]

            def share(mask: np.ndarray, tol: float) -> str:
                return "–" if not mask.any() else f"{(d[mask] <= tol).mean():.2f}"

            medians = " / ".join("–" if not m.any() else f"{np.median(d[m]):.3f}" for m in (b, ~b))
            cells = [f"{share(b, t)} / {share(~b, t)}" for t in TOLERANCES]
            table.append(f"| {name} | {b.mean():.3f} | {medians} | " + " | ".join(cells) + " |")
    lines += rows
    lines += [
        "",
        "The same plans judged step by step instead: a plan's worst step is its largest distance to",
        "the nearest of 20,000 expert states (state dims, normalised). \"match at t\" is worst step <= t.",
        "",
        lines[-len(rows) - 2].replace("median divergence", "median worst step"),
        lines[-len(rows) - 1],
        *support_rows,
    ]
    write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
