"""Checksums of dataset files, and the error raised when one does not match."""

from __future__ import annotations

import hashlib
from pathlib import Path


class DatasetIntegrityError(ValueError):
    """A downloaded or local dataset file does not match its recorded checksum."""


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
