"""How many CPU cores this process may use, and so how many worker processes a pool gets by default."""

from __future__ import annotations

import os


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS reports one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def worker_count(requested: int | None = None) -> int:
    """Processes of a pool (a dataset build's, the leaderboard's): ``requested``, else the usable cores."""
    if requested is not None:
        if requested < 1:
            raise ValueError(f"workers must be >= 1, got {requested}")
        return requested
    return usable_cores()
