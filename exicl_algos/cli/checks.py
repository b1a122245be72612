"""Checks and error reporting the ``exicl`` commands share: one line and a non-zero exit, not a traceback."""

from __future__ import annotations

from pathlib import Path
from typing import NoReturn, Optional

import typer

MAX_SEED = 2**32 - 1  # seeds feed numpy's and torch's unsigned generators, often plus an offset


def directory_option(path: Optional[Path], param_hint: str) -> None:
    """BadParameter when ``path`` (to be used or made as a directory) or an existing parent of it is a file."""
    if path is None:
        return
    existing = next((p for p in (path, *path.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise typer.BadParameter(f"{existing} is a file, not a directory", param_hint=param_hint)


def file_option(path: Path, param_hint: str) -> None:
    """BadParameter when ``path`` (a file to write) is a directory or sits under a file."""
    if path.is_dir():
        raise typer.BadParameter(f"{path} is a directory, not a file", param_hint=param_hint)
    directory_option(path.parent, param_hint)


def fail(err: Exception) -> NoReturn:
    """Print ``error: <err>`` (its first line) to stderr and exit with status 1."""
    lines = str(err).strip().splitlines()
    typer.echo(f"error: {lines[0] if lines else type(err).__name__}", err=True)
    raise typer.Exit(1)
