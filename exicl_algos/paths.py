"""Where the package reads and writes its artifacts."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    """The ``datasets/`` folder: checkpoints, manifest, cards (``EXICL_DATA_DIR`` overrides)."""
    return Path(os.environ.get("EXICL_DATA_DIR", PROJECT_ROOT / "datasets"))


def expert_dir(env_id: str) -> Path:
    from exicl_envs.registry import get_entry

    return data_dir() / "experts" / get_entry(env_id).slug
