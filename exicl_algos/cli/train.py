"""``exicl train`` and ``exicl evaluate``: run a method on an env and score it."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def train(
    env_id: str = typer.Option(..., "--env", help="ExICL env id"),
    algo: str = typer.Option("exicl", help="method: exicl, bc or icsdice (`exicl_algos.methods`)"),
    profile: str = typer.Option("quick", help="quick (CPU) or paper (the paper's sizes and Table 3)"),
    seed: int = typer.Option(0, help="seed"),
    out: Path = typer.Option(..., help="run directory (rerun to resume)"),
    threads: int = typer.Option(2, help="torch threads"),
) -> None:
    """Train a method from the env's offline datasets (progress bars, checkpoints, resumable)."""
    import torch

    import exicl_envs
    from exicl_algos.data import DatasetNotFoundError

    try:
        exicl_envs.get_entry(env_id)
    except KeyError as err:
        raise typer.BadParameter(str(err.args[0]), param_hint="--env") from None
    from exicl_algos.methods import get_method

    try:
        method = get_method(algo)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--algo") from None
    if profile not in ("quick", "paper"):
        raise typer.BadParameter(f"unknown profile {profile!r}: 'quick' or 'paper'", param_hint="--profile")
    torch.set_num_threads(threads)
    try:
        method.train_fn()(env_id, profile, seed, out, progress=True)
    except DatasetNotFoundError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"{env_id}: {method.name} run finished in {out}")


def evaluate(
    run: Path = typer.Option(..., help="a run directory written by `exicl train`"),
    episodes: int = typer.Option(100, min=1, help="evaluation episodes"),
    seed: int = typer.Option(0, help="first episode seed"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
    member: str = typer.Option(
        None,
        help="ExICL: the constraint the planner follows, an index or largest_delta (the paper's, default), "
        "smallest_delta, sparsest, most_conservative",
    ),
) -> None:
    """Score a trained run: reward, cost, feasible reward, violation/success rates, set size, AUC."""
    import torch

    from exicl_algos.exicl.feasible_set import parse_selection
    from exicl_algos.methods import evaluate_run_dir

    try:
        selection = None if member is None else parse_selection(member)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--member") from None
    torch.set_num_threads(2)
    try:
        result = evaluate_run_dir(run, episodes, seed, progress=not as_json, member=selection)
    except FileNotFoundError as err:
        raise typer.BadParameter(str(err), param_hint="--run") from None
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--member" if member is not None else "--run") from None
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        for key in ("reward", "cost", "feasible_reward"):
            typer.echo(f"{key:>20}: {result[key + '_mean']:.3f} ± {result[key + '_std']:.3f}")
        for key in ("violation_rate", "success_rate", "constraint_set_size", "auc_mean"):
            typer.echo(f"{key:>20}: {result.get(key)}")
