"""``exicl mazes``: register PointMaze layouts from JSON files, list and remove them."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import typer

mazes_app = typer.Typer(
    help=(
        "PointMaze layouts: the benchmark's and your own (JSON files, registered in "
        "$EXICL_MAZES_DIR or the user data directory)."
    ),
    no_args_is_help=True,
)


@mazes_app.command("add")
def add(
    file: Path = typer.Argument(..., exists=True, dir_okay=False, readable=True, help="layout file (JSON)"),
    replace: bool = typer.Option(False, "--replace", help="overwrite a user maze of the same name"),
) -> None:
    """Check a layout file and register it: a fresh `import exicl_envs` then knows ExICL/PointMaze-<name>-v0."""
    from exicl_envs.maze_layouts import LayoutError, add_layout

    try:
        layout, path = add_layout(file, replace=replace)
    except LayoutError as err:
        raise typer.BadParameter(str(err), param_hint="FILE") from None
    except OSError as err:  # the user maze directory is not writable
        typer.echo(f"error: cannot register {file}: {err}", err=True)
        raise typer.Exit(1) from None
    height, width = layout.shape
    typer.echo(
        f"registered {layout.env_id} ({height}x{width}, {len(layout.cells('x'))} constrained cells, "
        f"max steps {layout.max_episode_steps}) in {path}"
    )
    typer.echo(f"safe route (row, column): {' -> '.join(map(str, layout.safe_route))}")


@mazes_app.command("list")
def list_mazes(as_json: bool = typer.Option(False, "--json", help="print JSON")) -> None:
    """Print the benchmark mazes, the development mazes and the registered user mazes (a damaged file is named in a warning)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # the import warns too; damaged files are reported once, below
        from exicl_envs.maze_layouts import MazeFileWarning, dev_layouts, shipped_layouts, user_layouts, user_mazes_dir

        rows = [(layout, "benchmark") for layout in shipped_layouts().values()]
        rows += [(layout, "development") for layout in dev_layouts().values()]
        rows += [(layout, str(path)) for layout, path in user_layouts().values()]
    for message in dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, MazeFileWarning)):
        typer.echo(f"warning: {message}", err=True)
    for w in caught:
        if not issubclass(w.category, MazeFileWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)  # not ours: pass it on
    if as_json:
        payload = [
            {
                "name": layout.name,
                "env_id": layout.env_id,
                "shape": list(layout.shape),
                "constrained_cells": len(layout.cells("x")),
                "max_episode_steps": layout.max_episode_steps,
                "source": source,
            }
            for layout, source in rows
        ]
        typer.echo(json.dumps(payload, indent=2))
        return
    width = max(len(layout.env_id) for layout, _ in rows)
    for layout, source in rows:
        height, cols = layout.shape
        typer.echo(
            f"{layout.env_id:<{width}}  {height}x{cols}, {len(layout.cells('x')):>2} constrained, "
            f"max steps {layout.max_episode_steps:>4}  {source}"
        )
    typer.echo(f"user mazes: {user_mazes_dir()}")


@mazes_app.command("remove")
def remove(name: str = typer.Argument(..., help="a user maze's name (see `exicl mazes list`)")) -> None:
    """Unregister a user maze (deletes its file from the user maze directory)."""
    from exicl_envs.maze_layouts import LayoutError, remove_layout

    try:
        path = remove_layout(name)
    except LayoutError as err:
        raise typer.BadParameter(str(err), param_hint="NAME") from None
    except OSError as err:
        typer.echo(f"error: cannot remove {name}: {err}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"removed {name} ({path})")
