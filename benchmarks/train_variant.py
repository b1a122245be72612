"""Train an ExICL run whose config differs from a profile's in named fields.

For experiments on model size and training length, e.g. a quick run with the
paper's U-Net trained four times longer::

    python benchmarks/train_variant.py --env ExICL/PointMaze-L-v0 --seed 0 --out runs/dev/l_wide \
        --diffusion width=32 'multipliers=[1, 2, 4, 8]' --set diffusion_steps=20000 --threads 1

Values are JSON. The run is an ordinary one (resumable, scored by
``exicl evaluate`` or ``benchmarks/planner_sweep.py``); its ``config.json``
records the changed fields.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch
from reexplore import parse_overrides  # (same folder)

from exicl_algos.exicl.config import ExICLConfig, exicl_config
from exicl_algos.exicl.diffusion import DiffusionConfig
from exicl_algos.exicl.train import run_exicl

NESTED = ("diffusion", "exploration")  # set through their own flags (exploration: benchmarks/reexplore.py)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True, help="ExICL env id")
    parser.add_argument("--profile", default="quick", help="profile the variant starts from")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="run directory (rerun to resume)")
    parser.add_argument("--set", nargs="*", default=[], help="ExICLConfig overrides NAME=JSON")
    parser.add_argument("--diffusion", nargs="*", default=[], help="DiffusionConfig overrides NAME=JSON")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = exicl_config(args.env, args.profile, args.seed)
    top = parse_overrides(args.set, ExICLConfig)
    if any(name in NESTED for name in top):
        raise SystemExit(f"set {', '.join(NESTED)} fields through their own flags, not --set")
    diffusion = replace(config.diffusion, **parse_overrides(args.diffusion, DiffusionConfig))
    run_exicl(replace(config, diffusion=diffusion, **top), args.out, progress=True)
    print(f"trained {args.out}")


if __name__ == "__main__":
    main()
