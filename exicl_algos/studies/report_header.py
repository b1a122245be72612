"""The first lines of a study's or benchmark's results file: title, the exact command, commit and setting."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Callable


def command_line() -> str:
    """This process's command as one would retype it: ``python -m package.module args`` for a
    module run with ``-m``, else ``python path/relative/to/here.py args``."""
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    program = ["-m", spec.name] if spec is not None and spec.name else [os.path.relpath(sys.argv[0])]
    return shlex.join(["python", *program, *sys.argv[1:]])


def report_header(title: str, setting: str) -> list[str]:
    """Markdown lines naming the command that produced the file (this process's argv) and the commit."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    return [f"# {title}", "", f"Command: `{command_line()}`", "", f"Commit {commit or 'unknown'}; {setting}", ""]


def write_run_reports(title: str, setting: str, runs: list[Path], report: Callable[[Path], list[str]], out: Path) -> None:
    """The header, then ``report(run)`` for each run, written to ``out`` and printed; a run that
    cannot be read (missing, or refused by the protocol) stops it with one line naming the run."""
    from exicl_algos.atomic import write_text

    lines = report_header(title, setting)
    for run in runs:
        try:
            lines += report(run)
        except (FileNotFoundError, ValueError) as error:
            raise SystemExit(f"{run}: {error}") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(out, "\n".join(lines))
    print("\n".join(lines))
