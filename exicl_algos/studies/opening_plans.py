"""Plans from an episode's first states: where the planner starts, and the verifier almost never does.

    python -m exicl_algos.studies.opening_plans --run runs/diagnosis/halfcheetah-obstacle/seed_100 \
        --run runs/diagnosis/highway-speedlimit/seed_100 --out results/offmaze/openings.md

For each finished ExICL run of a tuning seed, the trajectory model samples unguided
plans (the verifier's sampling settings, no constraint) from three kinds of start:

* the first states of random training-expert windows: what the verifier plans from;
* the training experts' episode first states (step 0), cycled through: where the
  planner starts every evaluation episode;
* the non-expert trajectories' first states, cycled through the same way.

Each row gives the verifier's statistic (the per-step distance to the nearest
training-expert window) against the run's match tolerance and against the
tolerance calibrated on the experts' own first windows
(``verifier.calibrated_opening_tolerance``), and how much of the plans the ground
truth charges (read here as evaluation only). The data's share of expert first
windows says which mode an unguided model follows from the first state.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from exicl_algos.exicl.run_store import load_run
from exicl_algos.exicl.train import training_windows
from exicl_algos.exicl.verifier import (
    calibrated_opening_tolerance,
    divergence_to_experts,
    generate_plans,
)
from exicl_algos.protocol import check_study, study_header
from exicl_algos.studies.offmaze_diagnosis import charged_shares, quantile_text
from exicl_algos.studies.report_header import write_run_reports

PLANS = 256  # plans per kind of start
OPENING_QUANTILE = 0.9  # of the experts' first windows, as the run's own tolerance (ExplorationConfig.match_quantile)


def cycled_first_states(windows: torch.Tensor, window_steps: np.ndarray, observation_dim: int, n: int = PLANS) -> torch.Tensor:
    """The first states of the ``windows`` (N, H, D) that open an episode (``window_steps`` == 0),
    repeated in turn up to ``n`` starts, (n, obs_dim)."""
    first = windows[torch.as_tensor(window_steps == 0), 0, :observation_dim]
    if not len(first):
        raise ValueError("no window starts at an episode's first step")
    return first[torch.arange(n) % len(first)]


def report(run_dir: Path) -> list[str]:
    """The report's lines for one run."""
    config, diffusion, _value, normalizer, _found, run = load_run(run_dir)
    check_study(config.env_id, [config.seed])
    obs_dim = run["obs_dim"]
    data = training_windows(config)
    windows = torch.as_tensor(normalizer.normalize(data.windows), dtype=torch.float32)
    steps, trajectory = data.starts[:, 1], data.starts[:, 0]
    expert = data.is_expert
    experts = windows[torch.as_tensor(expert)]
    opening_tolerance = calibrated_opening_tolerance(
        experts, torch.as_tensor(trajectory[expert]), torch.as_tensor(steps[expert]), obs_dim, OPENING_QUANTILE
    )
    tolerance = run["match_tolerance"]
    n_expert_openings, n_other_openings = int((expert & (steps == 0)).sum()), int((~expert & (steps == 0)).sum())
    rng = np.random.default_rng(config.seed)
    starts = {
        "random training-expert windows (the verifier's starts)": experts[torch.as_tensor(rng.permutation(len(experts))[:PLANS]), 0, :obs_dim],
        "the experts' episode first states (the planner's)": cycled_first_states(experts, steps[expert], obs_dim),
    }
    if n_other_openings:
        starts["the non-expert trajectories' first states"] = cycled_first_states(windows[torch.as_tensor(~expert)], steps[~expert], obs_dim)
    lines = [
        f"## `{config.env_id}`, seed {config.seed} (`{run_dir.as_posix()}`)",
        "",
        study_header([config.env_id], [config.seed], []),
        "",
        (
            f"{run['diffusion_steps']} diffusion steps (episode_start_share {config.episode_start_share}). Episode first windows "
            f"in the training data: {n_expert_openings} expert, {n_other_openings} non-expert "
            f"({n_expert_openings / max(1, n_expert_openings + n_other_openings):.2f} expert). Match tolerance {tolerance:.3f}; "
            f"calibrated on the experts' first windows ({OPENING_QUANTILE} quantile, each against the other trajectories): "
            f"{opening_tolerance:.3f}."
        ),
        "",
        f"{PLANS} unguided plans from each kind of start; divergence quantiles 0.1 / 0.5 / 0.9.",
        "",
        "| plans from | divergence | match at the tolerance | match at the opening tolerance | charged steps | windows with a charged step |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, start_states in starts.items():
        generator = torch.Generator().manual_seed(config.seed)
        plans = generate_plans(diffusion, start_states, None, 0.0, config.exploration.verifier, None, generator, gamma=config.gamma)
        divergence = divergence_to_experts(plans, experts, obs_dim)
        raw = normalizer.unnormalize(plans.numpy().astype(np.float64))[..., :obs_dim]
        charged, charged_windows = charged_shares(config.env_id, raw)
        lines.append(
            f"| {name} | {quantile_text(divergence)} | {float((divergence <= tolerance).float().mean()):.2f} | "
            f"{float((divergence <= opening_tolerance).float().mean()):.2f} | {charged:.3f} | {charged_windows:.2f} |"
        )
    return lines + [""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, action="append", required=True, help="a finished ExICL run of a tuning seed (repeatable)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", type=Path, required=True, help="markdown file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    write_run_reports("Plans from an episode's first states", "one torch thread.", args.run, report, args.out)


if __name__ == "__main__":
    main()
