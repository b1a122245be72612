"""ExICL's feasible set against the exploration baselines: how diverse at equal feasibility.

    python benchmarks/set_diversity.py --run runs/tune/island-s100 --run runs/tune/chevron-s100 \
        --n 3 --out results/one_config/diversity.md --threads 1

For each run, the random-noise and random-init sets of paper Fig. 4
(``exicl explore-baselines``; made here when ``<run>/exploration_baselines/`` lacks them)
are judged by the run's own verifier, as ExICL's members were. Only accepted members
count, so every set compared is feasible by the same test. For each set the table gives
its accepted share, the members' AUC on the run's held-out labelled pairs, and three
diversity figures of ``constraint_metrics.set_diversity`` over the held-out expert and
every non-expert trajectory's cumulative learned cost: the mean pairwise L1 between
members, the std across the set (both carry the costs' scale), and the mean pairwise rank
correlation (scale-free).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from exicl_algos.atomic import write_text
from exicl_algos.constraint_metrics import constraint_auc, labelled_pairs, set_diversity
from exicl_algos.exicl.feasible_set import FeasibleSet
from exicl_algos.exicl.set_analysis import BASELINES_DIR, run_exploration_baselines, scored_trajectories, trajectory_costs
from exicl_algos.exicl.train import load_run, pair_cost
from exicl_algos.protocol import check_study, study_header

SETS = ("random_noise", "random_init")


def set_row(name: str, found: FeasibleSet, normalizer, pairs, labelled, labels) -> str:
    accepted = found.feasible()
    models = [found.models[i] for i in accepted]
    if not models:
        return f"| {name} | 0/{len(found)} | – | – | – | – |"
    aucs = [constraint_auc(pair_cost(m, normalizer), labelled, labels) for m in models]
    diversity = set_diversity(trajectory_costs(models, normalizer, pairs))
    return (
        f"| {name} | {len(accepted)}/{len(found)} | {np.mean(aucs):.3f} ({min(aucs):.3f}-{max(aucs):.3f}) "
        f"| {diversity['mean_pairwise_l1']:.3f} | {diversity['std_across_set']:.3f} "
        f"| {'–' if len(models) < 2 else format(diversity['mean_pairwise_rank_correlation'], '.3f')} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, action="append", required=True, help="finished ExICL run (repeatable)")
    parser.add_argument("--n", type=int, default=3, help="candidates per baseline, when they are made here")
    parser.add_argument("--sigma", type=float, default=0.5, help="random noise: parameter noise relative to each tensor's std")
    parser.add_argument("--seed", type=int, default=0, help="seed of the baselines")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    configs = {run: json.loads((run / "config.json").read_text()) for run in args.run}
    env_ids = list(dict.fromkeys(c["env_id"] for c in configs.values()))
    seeds = [c["seed"] for c in configs.values()]
    try:
        check_study(env_ids, seeds)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    lines = [
        "# Feasible-set diversity: ExICL against the exploration baselines",
        "",
        f"Command: `{shlex.join(['python', 'benchmarks/set_diversity.py', *sys.argv[1:]])}`",
        "",
        study_header(env_ids, seeds, []),
        "",
        "Accepted members only (each set judged by the run's own verifier). AUC: mean (range) over the",
        "accepted members, on the run's held-out labelled pairs. Diversity: mean pairwise L1 and std across",
        "the set of the members' cumulative costs of the held-out expert and every non-expert trajectory, and",
        "the mean pairwise Spearman correlation of those costs (scale-free; lower: more diverse in shape).",
        "",
    ]
    for run_dir in args.run:
        if not all((run_dir / BASELINES_DIR / name / "index.json").is_file() for name in SETS):
            print(f"{run_dir}: running the exploration baselines ({args.n} candidates each)", flush=True)
            run_exploration_baselines(run_dir, n=args.n, sigma=args.sigma, seed=args.seed)
        config, _, _, normalizer, found, _ = load_run(run_dir)
        pairs, _ = scored_trajectories(config)
        labelled, labels = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)
        lines += [
            f"## `{config.env_id}`, seed {config.seed} (`{run_dir}`)",
            "",
            "| set | accepted | AUC | mean pairwise L1 | std across set | mean pairwise rank correlation |",
            "|---|---:|---:|---:|---:|---:|",
            set_row("ExICL", found, normalizer, pairs, labelled, labels),
        ]
        for name in SETS:
            baseline = FeasibleSet.load(run_dir / BASELINES_DIR / name)
            lines.append(set_row(name.replace("_", " "), baseline, normalizer, pairs, labelled, labels))
        lines.append("")
        write_text(args.out, "\n".join(lines))  # after every run, so a long study keeps what it has
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
