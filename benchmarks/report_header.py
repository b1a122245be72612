"""The first lines of a benchmark's results file: title, the exact command, commit and setting."""

from __future__ import annotations

import shlex
import subprocess
import sys


def report_header(title: str, setting: str) -> list[str]:
    """Markdown lines naming the command that produced the file (this process's argv) and the commit."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    return [f"# {title}", "", f"Command: `python {shlex.join(sys.argv)}`", "", f"Commit {commit or 'unknown'}; {setting}", ""]
