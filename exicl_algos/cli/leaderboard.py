"""``exicl leaderboard``: run a suite's (env, method, seed) jobs and regenerate the tables and figures.

It is the one command that uses the report seeds and resets (:mod:`exicl_algos.protocol`).
"""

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

from exicl_algos.cli.checks import directory_option
from exicl_algos.methods import METHODS
from exicl_algos.protocol import REPORT_SEEDS

EXPLORATION_SIGMA = 0.5  # random noise: the parameter noise relative to each tensor's std (`exicl explore-baselines`' default)
_VERSIONED = ("exicl", "torch", "gymnasium", "gymnasium-robotics", "minari", "mujoco", "stable-baselines3", "highway-env")


def leaderboard(
    suite: Optional[str] = typer.Option(None, help="pointmaze (default), mujoco, highway or all"),
    env_id: Optional[str] = typer.Option(
        None, "--env", help="one env instead of a suite (any maze)"
    ),
    methods: Optional[list[str]] = typer.Option(None, "--methods", help="methods (repeatable; default: every registered method, `exicl_algos.methods`)"),
    seeds: int = typer.Option(len(REPORT_SEEDS), min=1, help="training seeds per (env, method): 0, 1, ..."),
    quick: bool = typer.Option(False, "--quick", help="quick profile, fewer evaluation episodes (--seeds still applies)"),
    episodes: Optional[int] = typer.Option(
        None, min=1, help="evaluation episodes per job (default 100 PointMaze / 10 MuJoCo / 100 highway; --quick 20 / 10 / 10)"
    ),
    out: Optional[Path] = typer.Option(
        None, help="where leaderboard.{md,csv,json} and figures/ go (default: the results store, with --env its <slug>/; "
        "the committed boards take an explicit --out results/...)"
    ),
    runs: Optional[Path] = typer.Option(None, help="results store (default runs/leaderboard[-quick])"),
    expert_episodes: Optional[int] = typer.Option(
        None, min=1, help="scarce-expert track: every method trains on this many expert trajectories (seeded subset)"
    ),
    workers: Optional[int] = typer.Option(None, min=1, help="jobs at once (a process pool, one torch thread per job, so results do not depend on it; default: the cores this process may use)"),
    figures: bool = typer.Option(True, help="draw results/figures/"),
    exploration_baselines: bool = typer.Option(
        False, "--exploration-baselines",
        help="also the exploration comparison (paper Table 4 / Fig. 4): make the random-noise and random-init sets "
        "of every finished ExICL job that lacks them (seeded from its seed), add an Exploration section and "
        "figures/exploration_comparison.png",
    ),
    exploration_candidates: int = typer.Option(
        3, min=1, help="with --exploration-baselines: candidates per baseline, for the runs that lack them (a random init "
        "re-learns phi, warm start included: ~10 min per candidate per maze at one thread)"
    ),
    no_verify: bool = typer.Option(
        False, "--no-verify", help="use local datasets as they are (no checksum check, scaled builds accepted)"
    ),
) -> None:
    """Run every unfinished job (resumable), then write the tables and figures."""
    from exicl_algos.leaderboard.figures import cost_maps, efficiency, exploration_comparison, exploration_scatter
    from exicl_algos.leaderboard.jobs import env_jobs, run_exploration_jobs, run_jobs, suite_jobs
    from exicl_algos.leaderboard.tables import aggregate, write_tables
    from exicl_algos.protocol import report_seeds

    methods = methods or list(METHODS)  # every registered method
    if suite is not None and env_id is not None:
        raise typer.BadParameter("give --suite or --env, not both", param_hint="--env")
    directory_option(out, "--out")
    directory_option(runs, "--runs")
    try:
        if env_id is None:
            suite = suite or "pointmaze"
            jobs = suite_jobs(suite, methods, seeds, quick, episodes=episodes, expert_episodes=expert_episodes)
        else:
            jobs = env_jobs([env_id], methods, seeds, quick, episodes=episodes, expert_episodes=expert_episodes)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    runs_root = runs or Path("runs") / ("leaderboard-quick" if quick else "leaderboard")
    out = out or default_out(env_id, runs_root)
    if no_verify:
        from exicl_algos.datasets.local import NO_VERIFY_ENV

        os.environ[NO_VERIFY_ENV] = "1"  # the job workers inherit it
    ready = _ensure_datasets(list(dict.fromkeys(j.env_id for j in jobs)))
    jobs = [j for j in jobs if j.env_id in ready]
    if not jobs:
        typer.echo("error: no env of the suite has its datasets; see the messages above", err=True)
        raise typer.Exit(1)
    from exicl_algos.cores import worker_count

    workers = worker_count(workers)
    typer.echo(f"{len(jobs)} jobs in {runs_root} ({workers} at once)")
    results, errors = run_jobs(jobs, runs_root, workers)
    comparisons = None
    if exploration_baselines:
        comparisons, failed = run_exploration_jobs(jobs, runs_root, workers, exploration_candidates, EXPLORATION_SIGMA)
        errors += failed
        for c in comparisons:
            made, seconds = c.pop("made_now"), c.pop("seconds")  # not stored: the board's numbers do not depend on them
            typer.echo(f"exploration: {c['env_id']} seed {c['seed']}: {'made the baselines, ' if made else ''}{seconds:g} s")
    for error in errors:
        typer.echo(f"failed: {error}", err=True)
    command = "exicl leaderboard " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["leaderboard"] else " ".join(sys.argv)
    if exploration_baselines and "--exploration-baselines" not in command.split():  # (called other than from argv)
        command += " --exploration-baselines"
    stamp = {
        "command": command,
        "git_commit": _git_commit(out),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seeds": report_seeds(seeds),
        "versions": _versions(),
        "machine": _machine(),
        "suite": suite,  # None with --env
        "envs": list(dict.fromkeys(j.env_id for j in jobs)),
        "methods": methods,
        "profile": "quick" if quick else "paper",
        "episodes": sorted({j.episodes for j in jobs}),
        "expert_episodes": expert_episodes,  # None: every expert trajectory
        "failed_jobs": errors,
        "exploration_baselines": (
            {"candidates": exploration_candidates, "sigma": EXPLORATION_SIGMA} if exploration_baselines else None
        ),
    }
    rows = aggregate(results)
    for path in write_tables(rows, stamp, out, comparisons):
        typer.echo(f"wrote {path}")
    if figures:
        drawn = cost_maps(jobs, runs_root, out / "figures", stamp)
        drawn += exploration_scatter(jobs, runs_root, out / "figures", stamp)
        drawn += efficiency(results, out / "figures", stamp)
        if comparisons:
            drawn += exploration_comparison(comparisons, out / "figures", stamp)
        for path in drawn:
            typer.echo(f"wrote {path}")
    if errors:
        raise typer.Exit(1)


def default_out(env_id: str | None, runs_root: Path) -> Path:
    """The results store for a suite, its ``<slug>/`` for one env: a board run without
    ``--out`` never overwrites the committed ones in ``results/``."""
    if env_id is None:
        return runs_root
    from exicl_envs.registry import get_entry

    return runs_root / get_entry(env_id).slug


def _ensure_datasets(env_ids: list[str]) -> list[str]:
    """Build the datasets that are missing or fail their check from the committed experts; return the envs that have data."""
    import exicl_envs
    from exicl_algos.cores import worker_count
    from exicl_algos.datasets.build import build_env_datasets_portable
    from exicl_algos.datasets.local import local_status, verification_enabled
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.sources import dataset_id, dataset_plan
    from exicl_algos.paths import data_dir

    manifest = Manifest(data_dir() / "manifest.json")
    ready = []
    for env_id in env_ids:
        states = {i: local_status(i, manifest) for i in (dataset_id(env_id, s.name) for s in dataset_plan(env_id).sources)}
        usable = {"verified"} if verification_enabled() else {"verified", "scaled", "damaged", "unrecorded"}
        if all(status.state in usable for status in states.values()):
            ready.append(env_id)
            continue
        why = "; ".join(f"{i}: {status.state}" for i, status in states.items() if status.state not in usable)
        typer.echo(f"building the datasets of {env_id} ({why}; checked against {manifest.path})")
        try:
            shipped = env_id in exicl_envs.ENV_IDS or env_id in exicl_envs.DEV_ENV_IDS  # a user maze: its build record
            build_env_datasets_portable(env_id, manifest.path if shipped else None, workers=worker_count())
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
