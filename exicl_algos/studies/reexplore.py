"""Re-run only the exploration (Algorithm 1) of a finished ExICL run with changed settings.

The trained models (normaliser, diffusion, reward value, inverse dynamics) are
copied from ``--run`` into ``--out``; ``run_exicl`` then resumes past their
training and explores again under the overridden exploration / verifier fields::

    python -m exicl_algos.studies.reexplore --run runs/dev/umaze --out runs/dev/umaze_tight \
        --verifier match_tolerance=0.3 --exploration 'deltas=[0.0, 0.05]' --threads 1

``--config`` sets ExICLConfig's own exploration fields (``cost_separating_auc=0.9``).
Values are JSON (``0.5``, ``[0.0, 0.05]``, ``null``). Score the result with
``exicl_algos/studies/exicl_report.py --run OUT --per-member``.

``--last-weights`` explores on the diffusion model's last training weights
instead of their moving average (``ExICLConfig.diffusion_ema_decay``): the
same training run, with and without the average (``docs/studies.md: diffusion_ema``).
"""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import fields, replace
from pathlib import Path

import torch

from exicl_algos.atomic import write_json
from exicl_algos.checkpoints import load_checkpoint, save_checkpoint
from exicl_algos.exicl.config import ExICLConfig
from exicl_algos.exicl.exploration import ExplorationConfig
from exicl_algos.exicl.run_store import (
    CONFIG_FILE,
    DIFFUSION_FILE,
    INVERSE_DYNAMICS_FILE,
    NORMALIZER_FILE,
    VALUE_FILE,
    read_config,
)
from exicl_algos.exicl.train import EXPLORATION_ONLY_FIELDS, run_exicl
from exicl_algos.exicl.verifier import VerifierConfig

# ExICLConfig's own fields an exploration may change (the nested configs have their own options).
CONFIG_FIELDS = tuple(name for name in EXPLORATION_ONLY_FIELDS if name not in ("exploration", "planner"))
TRAINED_FILES = (CONFIG_FILE, NORMALIZER_FILE, DIFFUSION_FILE, VALUE_FILE, INVERSE_DYNAMICS_FILE)


def parse_overrides(pairs: list[str], target: type, only: tuple[str, ...] | None = None) -> dict:
    """``["name=json", ...]`` -> ``{name: value}``, refusing names ``target`` does not have
    (or, given ``only``, names outside it)."""
    known = {f.name for f in fields(target)} & set(only or [f.name for f in fields(target)])
    out = {}
    for pair in pairs:
        name, sep, raw = pair.partition("=")
        if not sep or name not in known:
            raise SystemExit(f"{pair!r}: expected NAME=VALUE with NAME one of {sorted(known)}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            raise SystemExit(f"{pair!r}: VALUE must be JSON (strings in double quotes)") from None
        out[name] = tuple(value) if isinstance(value, list) else value
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="finished ExICL run whose models are reused")
    parser.add_argument("--out", type=Path, required=True, help="new run directory (must not exist)")
    parser.add_argument("--verifier", nargs="*", default=[], help="VerifierConfig overrides NAME=JSON")
    parser.add_argument("--exploration", nargs="*", default=[], help="ExplorationConfig overrides NAME=JSON")
    parser.add_argument("--config", nargs="*", default=[], help=f"ExICLConfig overrides NAME=JSON, NAME one of {list(CONFIG_FIELDS)}")
    parser.add_argument("--cost-dims", type=int, nargs="+", default=None, help="phi reads these dims of x_t only")
    parser.add_argument("--cost-fourier-octaves", type=int, default=None, help="phi also sees sin/cos of its inputs")
    parser.add_argument("--last-weights", action="store_true", help="use the diffusion model's last weights, not their average")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    missing = [f for f in TRAINED_FILES if not (args.run / f).is_file()]
    if missing:
        raise SystemExit(f"{args.run} lacks {', '.join(missing)}: train it with `exicl train` first")
    if args.out.exists():
        raise SystemExit(f"{args.out} exists; choose a new --out")
    config = read_config(args.run)
    verifier = replace(config.exploration.verifier, **parse_overrides(args.verifier, VerifierConfig))
    exploration = replace(
        config.exploration, verifier=verifier, **parse_overrides(args.exploration, ExplorationConfig)
    )
    config = replace(config, **parse_overrides(args.config, ExICLConfig, CONFIG_FIELDS))
    if args.cost_dims is not None:
        config = replace(config, cost_feature_dims=tuple(args.cost_dims))
    if args.cost_fourier_octaves is not None:
        config = replace(config, cost_fourier_octaves=args.cost_fourier_octaves)
    args.out.mkdir(parents=True)
    for name in TRAINED_FILES:
        shutil.copy(args.run / name, args.out / name)
    if args.last_weights:
        if config.diffusion_ema_decay is None:
            raise SystemExit(f"{args.run}'s diffusion model has no weight average; --last-weights changes nothing")
        checkpoint = load_checkpoint(args.out / "diffusion.pt")
        del checkpoint["ema"], checkpoint["ema_updates"]
        save_checkpoint(checkpoint, args.out / "diffusion.pt")
        config = replace(config, diffusion_ema_decay=None)
        write_json(args.out / "config.json", config.as_dict())
    run_exicl(replace(config, exploration=exploration), args.out, progress=True)
    run = json.loads((args.out / "run.json").read_text())
    print(json.dumps(run["exploration"]))
    for m in run["members"]:
        v = m["verdict"]
        print(
            f"delta {m['delta']}: accepted {m['accepted']} after {m['iterations']} loops, lambda "
            f"{m['lagrange_multiplier']:.2f}, match {v['match_rate']:.3f}, sparsity {m['sparsity']:.4f}, AUC {m['auc']}"
        )


if __name__ == "__main__":
    main()
