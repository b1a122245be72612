"""Run-directory checkpoints that carry a SHA-256 checksum, so a damaged file is an error naming it.

A checkpoint is one file (written atomically): ``torch.save`` of
``{"format": FORMAT, "sha256": <hex digest of the payload>, "payload": <uint8 tensor>}``,
where the payload is the ``torch.save`` bytes of the saved object. Loading
checks the digest before it unpickles the payload.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import torch

from exicl_algos.atomic import torch_save

FORMAT = "exicl-checkpoint/1"
RETRAIN = "delete it and rerun `exicl train` with the same arguments to retrain it"


class CheckpointError(ValueError):
    """A run-directory file (checkpoint or JSON record) is damaged, truncated or of an unknown format."""


def save_checkpoint(obj: object, path: Path) -> None:
    """``torch.save`` ``obj`` to ``path`` with its checksum, through a temporary file and a rename."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    payload = buffer.getvalue()
    wrapper = {
        "format": FORMAT,
        "sha256": hashlib.sha256(payload).hexdigest(),
        # A tensor, not bytes: stored as its own zip record instead of inside the pickle.
        "payload": torch.frombuffer(bytearray(payload), dtype=torch.uint8),
    }
    torch_save(wrapper, Path(path))  # one file, one rename: checksum and payload can never disagree


def load_checkpoint(path: Path, advice: str = RETRAIN) -> object:
    """The object :func:`save_checkpoint` wrote to ``path``; CheckpointError (naming ``path``
    and ending with ``advice``) when the file is damaged or is not such a checkpoint.
    A missing file raises FileNotFoundError as usual."""
    path = Path(path)
    try:
        wrapper = torch.load(path, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # noqa: BLE001  (truncated file, bad zip, broken pickle: all one diagnosis)
        raise CheckpointError(f"{path} is damaged ({_brief(err)}); {advice}") from None
    if not (isinstance(wrapper, dict) and wrapper.get("format") == FORMAT):
        raise CheckpointError(f"{path} is not an {FORMAT} file (written by an older version?); {advice}")
    payload, digest = wrapper.get("payload"), wrapper.get("sha256")
    if not (isinstance(payload, torch.Tensor) and payload.dtype == torch.uint8 and isinstance(digest, str)):
        raise CheckpointError(f"{path} is damaged (its payload or checksum is missing); {advice}")
    raw = payload.numpy().tobytes()
    if hashlib.sha256(raw).hexdigest() != digest:
        raise CheckpointError(f"{path} is damaged (its SHA-256 checksum does not match its contents); {advice}")
    try:
        # Checked bytes this code wrote, but still only tensors and plain containers.
        return torch.load(io.BytesIO(raw), weights_only=True)
    except Exception as err:  # noqa: BLE001
        raise CheckpointError(f"{path} has a payload that does not load ({_brief(err)}); {advice}") from None


def read_json(path: Path, advice: str = RETRAIN) -> object:
    """The JSON in ``path``; CheckpointError naming it when it does not parse (FileNotFoundError when missing)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{path} is damaged (not valid JSON: {_brief(err)}); {advice}") from None


def _brief(err: Exception) -> str:
    """``err`` as one short line for a message: its type and first sentence."""
    lines = str(err).strip().splitlines()
    if not lines:
        return type(err).__name__
    return f"{type(err).__name__}: {lines[0].split('. ')[0].rstrip('.')[:160]}"
