"""``exicl envs``: list the registered envs and save pictures of their constraints."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from exicl_algos.cli.checks import MAX_SEED, file_option

envs_app = typer.Typer(help="The constrained environments.", no_args_is_help=True)


@envs_app.command("list")
def list_envs() -> None:
    """Print every env id with its constraint, reward and time limit."""
    import exicl_envs

    width = max(len(i) for i in exicl_envs.ENV_IDS)
    for entry in exicl_envs.ENVS.values():
        typer.echo(f"{entry.env_id:<{width}}  cost 1 when {entry.constraint.description}")
        typer.echo(f"{'':<{width}}  reward: {entry.reward}; max steps {entry.max_episode_steps}")


@envs_app.command("render")
def render(
    env_id: str = typer.Argument(..., help="an id from `exicl envs list`"),
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="reset seed"),
) -> None:
    """Save one frame that shows the constraint (red cells, the x = -3 marker, a speed gauge)."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering
    import gymnasium
    import matplotlib.image

    import exicl_envs

    try:
        exicl_envs.get_entry(env_id)
    except KeyError as err:
        raise typer.BadParameter(str(err.args[0]), param_hint="ENV_ID") from None
    file_option(out, "--out")
    env = gymnasium.make(env_id, render_mode="rgb_array")
    env.reset(seed=seed)
    env.unwrapped.showcase()
    frame = env.render()
    env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    matplotlib.image.imsave(tmp, frame)
    os.replace(tmp, out)
    typer.echo(f"wrote {out} ({frame.shape[1]}x{frame.shape[0]})")
