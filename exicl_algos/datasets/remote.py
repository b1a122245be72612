"""Minari remotes served from a directory or over HTTP.

Minari 0.5 knows two remotes (``gcp://``, ``hf://``), both needing cloud
packages and a network. This module adds two more to Minari's remote registry,
so ``minari.load_dataset(id, download=True)`` works with
``MINARI_REMOTE=file:///path/to/remote`` or ``MINARI_REMOTE=http://host/path``
once ``exicl_algos.datasets`` is imported.

A remote is a directory laid out as Minari lays out its local storage,
plus an ``index.json`` listing every dataset file with its size and sha256::

    <root>/index.json
    <root>/exicl/namespace_metadata.json
    <root>/exicl/pointmaze-l/namespace_metadata.json
    <root>/exicl/pointmaze-l/expert-v0/data/metadata.json
    <root>/exicl/pointmaze-l/expert-v0/data/main_data.hdf5

``publish`` writes such a directory; any static web server (``python -m
http.server``, a release host) then serves it as an HTTP remote. Downloads go
to a hidden temporary directory, every file is checked against the index, and
only a complete, verified dataset is moved into place.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import urllib.error
import urllib.request
from abc import abstractmethod
from pathlib import Path
from typing import Iterable, Optional

from minari.storage import remotes as minari_remotes
from minari.storage.remotes.cloud_storage import CloudStorage

INDEX_FILE = "index.json"
INDEX_FORMAT = "exicl-minari-remote/1"
NAMESPACE_METADATA = "namespace_metadata.json"


class DatasetIntegrityError(ValueError):
    """A downloaded or local dataset file does not match its recorded checksum."""


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class _IndexedRemote(CloudStorage):
    """Shared logic: everything is found through ``index.json``."""

    def __init__(self, name: str, token: Optional[str] = None) -> None:
        self.name = name
        self._index: dict | None = None

    @property
    @abstractmethod
    def url(self) -> str:
        """The remote as a URL (for messages)."""

    @abstractmethod
    def _read(self, relative: str) -> bytes:
        """Bytes of one file of the remote; ``FileNotFoundError`` if absent."""

    def index(self) -> dict:
        if self._index is None:
            try:
                self._index = json.loads(self._read(INDEX_FILE))
            except FileNotFoundError:
                raise FileNotFoundError(
                    f"{self.url} is not an ExICL Minari remote: no {INDEX_FILE} "
                    "(create one with `exicl datasets publish --remote ...`)"
                ) from None
            if self._index.get("format") != INDEX_FORMAT:
                raise ValueError(f"{self.url}/{INDEX_FILE}: unknown format {self._index.get('format')!r}")
        return self._index

    def list_datasets(self, prefix: Optional[str] = None) -> Iterable[str]:
        return [d for d in sorted(self.index()["datasets"]) if prefix is None or d.startswith(prefix)]

    def get_dataset_metadata(self, dataset_id: str) -> dict:
        self._entry(dataset_id)
        return json.loads(self._read(f"{dataset_id}/data/metadata.json"))

    def list_namespaces(self) -> Iterable[str]:
        return list(self.index().get("namespaces", []))

    def download_namespace_metadata(self, namespace: str, path: Path) -> None:
        target = Path(path) / namespace / NAMESPACE_METADATA
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(self._read(f"{namespace}/{NAMESPACE_METADATA}"))

    def _entry(self, dataset_id: str) -> dict:
        try:
            return self.index()["datasets"][dataset_id]
        except KeyError:
            raise KeyError(f"dataset {dataset_id!r} is not on the remote {self.url}") from None

    def download_dataset(self, dataset_id: str, path: Path) -> None:
        """Fetch every file of ``dataset_id``, verify it, then move the whole dataset into ``path``."""
        entry = self._entry(dataset_id)
        root = Path(path)
        staging = Path(tempfile.mkdtemp(prefix=".exicl-download-", dir=root))
        try:
            for relative, expected in sorted(entry["files"].items()):
                target = staging / relative
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(self._read(f"{dataset_id}/{relative}"))
                size, digest = target.stat().st_size, sha256_of(target)
                if size != expected["size"] or digest != expected["sha256"]:
                    raise DatasetIntegrityError(
                        f"{dataset_id}: {relative} from {self.url} is corrupt or incomplete "
                        f"({size} bytes, sha256 {digest[:12]}…; expected {expected['size']} bytes, "
                        f"sha256 {expected['sha256'][:12]}…); nothing was installed"
                    )
            final = root / dataset_id
            if final.exists():
                shutil.rmtree(final)
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging, final)
        finally:
            if staging.exists():
                shutil.rmtree(staging, ignore_errors=True)

    def upload_namespace(self, namespace: str) -> None:
        raise NotImplementedError("publish with `exicl datasets publish`, which writes namespaces too")


class DirectoryRemote(_IndexedRemote):
    """``file:///absolute/path``: a remote in a local (or mounted) directory."""

    @property
    def root(self) -> Path:
        return Path(self.name)

    @property
    def url(self) -> str:
        return f"file://{self.name}"

    def _read(self, relative: str) -> bytes:
        return (self.root / relative).read_bytes()

    def upload_dataset(self, dataset_id: str) -> None:
        from exicl_algos.datasets.publish import publish_datasets

        publish_datasets([dataset_id], self.root)


class HttpRemote(_IndexedRemote):
    """``http://host[:port]/path`` or ``https://...``: a published directory behind a web server."""

    scheme = "http"

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.name.rstrip('/')}"

    def _read(self, relative: str) -> bytes:
        try:
            with urllib.request.urlopen(f"{self.url}/{relative}", timeout=60) as response:
                return response.read()
        except urllib.error.HTTPError as err:
            if err.code == 404:
                raise FileNotFoundError(f"{self.url}/{relative}") from None
            raise

    def upload_dataset(self, dataset_id: str) -> None:
        raise NotImplementedError(
            "HTTP remotes are read-only: publish into a directory and serve it with a web server"
        )


class HttpsRemote(HttpRemote):
    scheme = "https"


def remote_for(url: str) -> _IndexedRemote:
    """The remote object for ``url`` (``file://``, ``http://``, ``https://`` or a plain directory path)."""
    if "://" not in url:
        return DirectoryRemote(str(Path(url).resolve()))
    scheme, name = url.split("://", 1)
    classes = {"file": DirectoryRemote, "http": HttpRemote, "https": HttpsRemote}
    if scheme not in classes:
        raise ValueError(f"unsupported remote {url!r}: use file://, http:// or https://")
    return classes[scheme](name)


def register_remotes() -> None:
    """Teach Minari the ``file://``, ``http://`` and ``https://`` remotes (idempotent)."""
    minari_remotes._registry["file"] = lambda: DirectoryRemote
    minari_remotes._registry["http"] = lambda: HttpRemote
    minari_remotes._registry["https"] = lambda: HttpsRemote
