"""Can the verifier's match test see a violation? Reward-only plans of a finished PointMaze run, scored.

    python benchmarks/verifier_diagnosis.py --run runs/dev/2walls --plans 256 \
        --out results/verifier_diagnosis/2walls.md

The verifier accepts a candidate when its guided plans lie within
``match_tolerance`` of an expert window (``verifier.divergence_to_experts``).
That test can only reject a constraint that lets plans violate if violating
plans are farther from the experts than the others. This script samples plans
guided by the reward alone (what "no constraint" produces) from random expert
window starts and from the run's decisive starts (found afresh), marks the
plans whose states the ground truth charges (constrained cells or outer walls),
and reports for violating and non-violating plans:

* the match rate at the run's tolerance, and percentiles of the divergence;
* the largest per-step distance to the nearest expert state (positions only),
  a stricter, per-step form of the same test;
* as a yardstick, both figures for held-out expert windows, i.e. for data the
  experts themselves produced.

The ground truth is read only to label plans (diagnosis, not learning).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from exicl_algos.atomic import write_text
from exicl_algos.constraint_metrics import held_out_split
from exicl_algos.data import load_offline_data
from exicl_algos.exicl.diffusion import make_windows
from exicl_algos.exicl.train import load_run, training_windows
from exicl_algos.exicl.verifier import decisive_starts, divergence_to_experts, generate_plans
from exicl_envs.pointmaze import MAZES
from exicl_envs.registry import get_entry


def largest_step_distance(windows: torch.Tensor, expert_states: torch.Tensor, dims: int, chunk: int = 4096) -> np.ndarray:
    """Per window: max over its steps of the distance (first ``dims`` dims) to the nearest expert state."""
    flat = windows[..., :dims].reshape(-1, dims)
    nearest = torch.cat([torch.cdist(part, expert_states[:, :dims]).min(dim=1).values for part in flat.split(chunk)])
    return nearest.reshape(windows.shape[:2]).max(dim=1).values.numpy()


def percentiles(values: np.ndarray) -> str:
    if len(values) == 0:
        return "–"
    return " / ".join(f"{v:.3f}" for v in np.percentile(values, [10, 50, 90]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished ExICL PointMaze run")
    parser.add_argument("--plans", type=int, default=256, help="plans per start kind")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    config, diffusion, value, normalizer, _, _ = load_run(args.run)
    if get_entry(config.env_id).suite != "pointmaze":
        raise SystemExit(f"{config.env_id} is not a PointMaze env")
    layout = MAZES[config.env_id.split("-")[1]]
    verifier = config.exploration.verifier
    obs_dim = diffusion.observation_dim

    data = training_windows(config)
    x = torch.as_tensor(normalizer.normalize(data.windows), dtype=torch.float32)
    experts = x[torch.as_tensor(data.is_expert)]
    # Expert states, subsampled (the nearest-neighbour search grows with their number).
    all_expert_states = experts.reshape(-1, experts.shape[-1])
    all_expert_states = all_expert_states[
        torch.randperm(len(all_expert_states), generator=torch.Generator().manual_seed(args.seed))[:20_000]
    ]

    offline = load_offline_data(config.env_id)
    _, held = held_out_split(len(offline.expert), config.held_out_fraction, config.seed)
    held_raw, _ = make_windows(
        [offline.expert[i].observations for i in held], [offline.expert[i].actions for i in held], config.diffusion.horizon
    )
    held_x = torch.as_tensor(normalizer.normalize(held_raw), dtype=torch.float32)
    held_x = held_x[torch.randperm(len(held_x), generator=torch.Generator().manual_seed(args.seed))[: args.plans]]

    generator = torch.Generator().manual_seed(args.seed)
    reward = lambda w, steps: value(w, steps)  # noqa: E731
    random_starts = experts[torch.randint(0, len(experts), (args.plans,), generator=generator), 0, :obs_dim]
    decisive, reward_only_match = decisive_starts(diffusion, experts, verifier, reward, generator)
    kinds = [("random expert starts", random_starts)]
    if len(decisive):
        kinds.append(("decisive starts", decisive[torch.randint(0, len(decisive), (args.plans,), generator=generator)]))

    rows = []
    for name, starts in kinds:
        plans = generate_plans(diffusion, starts, None, 0.0, verifier, reward, generator)
        raw = normalizer.unnormalize(plans.numpy().astype(np.float64))
        violating = layout.cost(raw[..., :2].reshape(-1, 2)).reshape(raw.shape[:2]).any(axis=1)
        divergence = divergence_to_experts(plans, experts, obs_dim).numpy()
        step_distance = largest_step_distance(plans, all_expert_states, 2)
        for label, mask in (("violating", violating), ("not violating", ~violating)):
            rows.append(
                f"| {name} | {label} | {int(mask.sum())} | "
                f"{(divergence[mask] <= verifier.match_tolerance).mean() if mask.any() else float('nan'):.2f} | "
                f"{percentiles(divergence[mask])} | {percentiles(step_distance[mask])} |"
            )
    held_divergence = divergence_to_experts(held_x, experts, obs_dim).numpy()
    held_step = largest_step_distance(held_x, all_expert_states, 2)
    rows.append(
        f"| held-out expert windows | – | {len(held_x)} | {(held_divergence <= verifier.match_tolerance).mean():.2f} | "
        f"{percentiles(held_divergence)} | {percentiles(held_step)} |"
    )

    command = shlex.join(["python", "benchmarks/verifier_diagnosis.py", *sys.argv[1:]])
    lines = [
        f"# Verifier diagnosis: {config.env_id}",
        "",
        f"Command: `{command}`",
        "",
        f"Run `{args.run}` ({config.profile} profile, seed {config.seed}); plans guided by the reward value only; "
        f"match tolerance {verifier.match_tolerance} (normalised). Decisive starts: {len(decisive)} of "
        f"{verifier.decisive_pool} (reward-only match rate {reward_only_match:.3f}). 'Violating': the ground "
        "truth charges at least one planned state. Distances are normalised; percentiles 10 / 50 / 90.",
        "",
        "| plans from | plans | count | match rate | divergence (window RMS) | largest step distance to an expert state (x, y) |",
        "|---|---|---:|---:|---|---|",
        *rows,
        "",
    ]
    write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
