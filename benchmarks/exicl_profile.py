"""Where an ExICL exploration and an evaluation spend their time: a cProfile summary.

    python benchmarks/exicl_profile.py --run runs/leaderboard-quick/pointmaze-umaze/exicl/seed_0 \
        --out results/exicl_profile.md

Two profiles on a finished run, whose files are only read:

* ``exploration``: Algorithm 1 re-run on a copy of the run's trained models (``run_exicl``
  resumes past their training), its warm start cut to ``--warm-start-steps`` and each
  round to ``--max-iterations`` loops so that it takes minutes;
* ``evaluation``: the run's planner for ``--episodes`` episodes (what ``exicl evaluate`` does),
  on tuning resets.

Each gets a table of the functions with the most time of their own (cProfile's tottime)
and of the package's entry points by cumulative time. One torch thread.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from exicl_algos.atomic import write_text
from exicl_algos.exicl.evaluate import evaluate_run
from exicl_algos.exicl.run_store import read_config
from exicl_algos.exicl.train import run_exicl
from exicl_algos.protocol import TUNING_RESET_MIN
from exicl_algos.studies.reexplore import TRAINED_FILES
from exicl_algos.studies.report_header import report_header

TOP = 12  # rows per table
ENTRY_POINTS = ("explore", "verify", "update_constraint", "support_weights", "warm_start", "sample", "evaluate_batched_policy", "_track")


def where(function: tuple[str, int, str]) -> str:
    """``(file, line, name)`` -> ``folder/file.py:line(name)``, short and free of machine paths."""
    path, line, name = function
    if path.startswith(("~", "<")):
        return name
    return f"{'/'.join(Path(path).parts[-2:])}:{line}({name})"


def table(stats: pstats.Stats, wall_s: float) -> list[str]:
    """Markdown lines: the top functions by own time, then the entry points by cumulative time."""
    rows = sorted(stats.stats.items(), key=lambda item: item[1][2], reverse=True)
    lines = ["| function (own time) | calls | own s | share | cumulative s |", "|---|---:|---:|---:|---:|"]
    for function, (_, calls, own, cumulative, _) in rows[:TOP]:
        lines.append(f"| `{where(function)}` | {calls} | {own:.1f} | {own / wall_s:.0%} | {cumulative:.1f} |")
    lines += ["", "| entry point (cumulative) | calls | cumulative s | share |", "|---|---:|---:|---:|"]
    entries = [(f, v) for f, v in stats.stats.items() if f[2] in ENTRY_POINTS and "exicl_algos" in f[0]]
    for function, (_, calls, _, cumulative, _) in sorted(entries, key=lambda item: item[1][3], reverse=True):
        lines.append(f"| `{where(function)}` | {calls} | {cumulative:.1f} | {cumulative / wall_s:.0%} |")
    return lines


def profiled(fn) -> tuple[pstats.Stats, float]:
    """Run ``fn`` under cProfile; its stats and wall-clock seconds."""
    profile = cProfile.Profile()
    started = time.perf_counter()
    profile.runcall(fn)
    return pstats.Stats(profile), time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished ExICL run")
    parser.add_argument("--warm-start-steps", type=int, default=300, help="the re-run's warm-start steps")
    parser.add_argument("--max-iterations", type=int, default=2, help="the re-run's loops per round")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    parser.add_argument("--out", type=Path, required=True, help="markdown file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = read_config(args.run)
    exploration = replace(
        config.exploration,
        warm_start_steps=min(args.warm_start_steps, config.exploration.warm_start_steps),
        max_iterations=args.max_iterations,
        min_iterations=min(config.exploration.min_iterations, args.max_iterations),
    )
    with tempfile.TemporaryDirectory() as scratch:
        for name in TRAINED_FILES:
            shutil.copy(args.run / name, Path(scratch) / name)
        explored, explore_s = profiled(lambda: run_exicl(replace(config, exploration=exploration), Path(scratch), progress=False))
    evaluated, evaluate_s = profiled(lambda: evaluate_run(args.run, args.episodes, seed=TUNING_RESET_MIN))
    lines = report_header(
        "Where ExICL's time goes: a cProfile summary",
        f"run `{args.run.as_posix()}` (`{config.env_id}`); one torch thread.",
    )
    heading = (
        f"## Exploration: warm start {exploration.warm_start_steps} steps, at most {exploration.max_iterations} loops "
        f"for each of {len(exploration.deltas)} deltas: {explore_s:.0f} s"
    )
    lines += [
        heading,
        "",
        *table(explored, explore_s),
        "",
        f"## Evaluation: {args.episodes} episodes from reset {TUNING_RESET_MIN}: {evaluate_s:.0f} s",
        "",
        *table(evaluated, evaluate_s),
        "",
        "Own time excludes the functions a function calls; cumulative includes them, so entry points overlap.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
