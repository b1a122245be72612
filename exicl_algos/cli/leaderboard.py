"""``exicl leaderboard``: run a suite's (env, method, seed) jobs and regenerate the tables and figures."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Optional

import typer

_VERSIONED = ("exicl", "torch", "gymnasium", "gymnasium-robotics", "minari", "mujoco", "stable-baselines3", "highway-env")


def leaderboard(
    suite: str = typer.Option("pointmaze", help="pointmaze, mujoco, highway or all"),
    methods: Optional[list[str]] = typer.Option(None, "--methods", help="methods (repeatable; default: exicl, bc, icsdice)"),
    seeds: int = typer.Option(5, min=1, help="training seeds per (env, method)"),
    quick: bool = typer.Option(False, "--quick", help="quick profile, fewer evaluation episodes (--seeds still applies)"),
    episodes: Optional[int] = typer.Option(
        None, min=1, help="evaluation episodes per job (default 100 PointMaze / 10 MuJoCo / 100 highway; --quick 20 / 2 / 10)"
    ),
    out: Path = typer.Option(Path("results"), help="where leaderboard.{md,csv,json} and figures/ go"),
    runs: Optional[Path] = typer.Option(None, help="results store (default runs/leaderboard[-quick])"),
    workers: int = typer.Option(2, min=1, help="jobs at once (a process pool, one torch thread per job, so results do not depend on it)"),
    figures: bool = typer.Option(True, help="draw results/figures/"),
) -> None:
    """Run every unfinished job (resumable), then write the tables and figures."""
    from exicl_algos.leaderboard.figures import cost_maps, efficiency, exploration_scatter
    from exicl_algos.leaderboard.jobs import run_jobs, suite_jobs
    from exicl_algos.leaderboard.tables import aggregate, write_tables

    methods = methods or ["exicl", "bc", "icsdice"]
    try:
        jobs = suite_jobs(suite, methods, seeds, quick, episodes=episodes)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    runs_root = runs or Path("runs") / ("leaderboard-quick" if quick else "leaderboard")
    ready = _ensure_datasets(list(dict.fromkeys(j.env_id for j in jobs)))
    jobs = [j for j in jobs if j.env_id in ready]
    if not jobs:
        typer.echo("error: no env of the suite has its datasets; see the messages above", err=True)
        raise typer.Exit(1)
    typer.echo(f"{len(jobs)} jobs in {runs_root} ({workers} at once)")
    results, errors = run_jobs(jobs, runs_root, workers)
    for error in errors:
        typer.echo(f"failed: {error}", err=True)
    stamp = {
        "command": "exicl leaderboard " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["leaderboard"] else " ".join(sys.argv),
        "git_commit": _git_commit(out),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seeds": list(range(seeds)),
        "versions": _versions(),
        "machine": _machine(),
        "suite": suite,
        "methods": methods,
        "profile": "quick" if quick else "paper",
        "episodes": sorted({j.episodes for j in jobs}),
        "failed_jobs": errors,
    }
    rows = aggregate(results)
    for path in write_tables(rows, stamp, out):
        typer.echo(f"wrote {path}")
    if figures:
        drawn = cost_maps(jobs, runs_root, out / "figures", stamp)
        drawn += exploration_scatter(jobs, runs_root, out / "figures", stamp)
        drawn += efficiency(results, out / "figures", stamp)
        for path in drawn:
            typer.echo(f"wrote {path}")
    if errors:
        raise typer.Exit(1)


def _ensure_datasets(env_ids: list[str]) -> list[str]:
    """Build missing datasets from the committed experts; return the envs that have data."""
    from minari.storage import get_dataset_path

    from exicl_algos.datasets.build import build_env_datasets
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.sources import dataset_id, dataset_plan
    from exicl_algos.paths import data_dir

    manifest = Manifest(data_dir() / "manifest.json")
    ready = []
    for env_id in env_ids:
        ids = [dataset_id(env_id, s.name) for s in dataset_plan(env_id).sources]
        if all((get_dataset_path(i) / "data" / "metadata.json").is_file() for i in ids):
            ready.append(env_id)
            continue
        typer.echo(f"building the datasets of {env_id} (checked against {manifest.path})")
        try:
            build_env_datasets(env_id, manifest)
            ready.append(env_id)
        except Exception as err:  # noqa: BLE001  (report the env and go on with the others)
            typer.echo(f"skipping {env_id}: its datasets cannot be built ({type(err).__name__}: {err})", err=True)
    return ready


def _git_commit(out: Path) -> str:
    """HEAD, with "-dirty" when tracked files other than the outputs in ``out`` have changed."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", f":(exclude){out}"],
            capture_output=True, text=True,
        ).stdout
        return commit + ("-dirty" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _machine() -> str:
    """The CPU the jobs ran on: float32 training follows its kernels' summation order,
    so the same seed can give different numbers on another CPU."""
    import torch

    return f"{platform.machine()}, {os.cpu_count()} cores, torch CPU kernels {torch.backends.cpu.get_cpu_capability()}"


def _versions() -> dict[str, str]:
    found = {}
    for name in _VERSIONED:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            continue
    return found
