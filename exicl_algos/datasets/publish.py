"""Lay local Minari datasets out as a remote (see :mod:`exicl_algos.datasets.remote`).

Publishing is atomic per remote: the new remote is assembled in a hidden sibling
folder (unchanged files hard-linked from the old one), every file the new index
lists is verified there, and only then is the folder swapped with the remote.
A failure at any step leaves the remote exactly as it was.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import tempfile
from pathlib import Path

from minari.namespace import namespace_hierarchy
from minari.storage import get_dataset_path

from exicl_algos.atomic import write_json
from exicl_algos.datasets import local
from exicl_algos.datasets.checksums import DatasetIntegrityError, sha256_of
from exicl_algos.datasets.manifest import Manifest
from exicl_algos.datasets.remote import INDEX_FILE, INDEX_FORMAT, NAMESPACE_METADATA


def _namespace_of(dataset_id: str) -> str | None:
    return dataset_id.rsplit("/", 1)[0] if "/" in dataset_id else None


def _link_or_copy(source: str, target: str) -> None:
    try:
        os.link(source, target)  # safe: published files are only ever replaced, never written in place
    except OSError:
        shutil.copy2(source, target)


def _swap(staging: Path, root: Path) -> None:
    """Put ``staging`` at ``root`` (and the old remote at ``staging``): one atomic exchange on Linux."""
    libc = ctypes.CDLL(None, use_errno=True)
    exchange = getattr(libc, "renameat2", None)
    at_fdcwd, rename_exchange = -100, 2
    if exchange is not None and exchange(at_fdcwd, os.fsencode(staging), at_fdcwd, os.fsencode(root), rename_exchange) == 0:
        return
    aside = staging.with_name(staging.name + "-old")  # no atomic exchange here: two renames
    os.rename(root, aside)
    os.rename(staging, root)
    os.rename(aside, staging)


def _check_publishable(dataset_ids: list[str], manifest: Manifest | None) -> None:
    for dataset_id in dataset_ids:
        if not (get_dataset_path(dataset_id) / "data" / "metadata.json").is_file():
            raise FileNotFoundError(
                f"dataset {dataset_id!r} is not in the local Minari root {get_dataset_path()}; "
                "build it first with `exicl datasets build`"
            )
        local.verify_local(dataset_id, manifest)


def publish_datasets(dataset_ids: list[str], root: Path, manifest: Manifest | None = None) -> dict:
    """Copy ``dataset_ids`` from the local Minari root into the remote directory ``root``, atomically.

    Every dataset is first verified (:func:`exicl_algos.datasets.local.verify_local`,
    against ``manifest``). Returns the new index. Datasets already on the remote are replaced.
    """
    root = Path(root).absolute()
    index_path = root / INDEX_FILE
    if root.exists() and not index_path.is_file() and any(root.iterdir()):
        raise FileExistsError(f"{root} is not empty and holds no {INDEX_FILE}: publish into a new or empty folder")
    _check_publishable(dataset_ids, manifest)
    index = json.loads(index_path.read_text()) if index_path.is_file() else {"format": INDEX_FORMAT, "datasets": {}}
    if index.get("format") != INDEX_FORMAT:
        raise DatasetIntegrityError(f"{index_path}: unknown format {index.get('format')!r}")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.exicl-publish-{os.getpid()}-", dir=root.parent))
    try:
        if root.exists():
            shutil.copytree(root, staging, copy_function=_link_or_copy, dirs_exist_ok=True)
        namespaces = set(index.get("namespaces", []))
        for dataset_id in dataset_ids:
            shutil.rmtree(staging / dataset_id, ignore_errors=True)
            files = {}
            for source in sorted(p for p in (get_dataset_path(dataset_id) / "data").iterdir() if p.is_file()):
                target = staging / dataset_id / "data" / source.name
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source, target)
                files[f"data/{source.name}"] = {"size": target.stat().st_size, "sha256": sha256_of(target)}
            record = local.read_record(dataset_id) or {}
            index["datasets"][dataset_id] = {"files": files, "scale": record.get("scale", 1.0)}
            for namespace in namespace_hierarchy(_namespace_of(dataset_id)):
                local_meta = get_dataset_path(namespace) / NAMESPACE_METADATA
                target = staging / namespace / NAMESPACE_METADATA
                target.unlink(missing_ok=True)  # a hard link to the old remote's copy: replace, never write through
                target.parent.mkdir(parents=True, exist_ok=True)
                if local_meta.is_file():
                    shutil.copyfile(local_meta, target)
                else:
                    target.write_text("{}")
                namespaces.add(namespace)
        index["namespaces"] = sorted(namespaces)
        index["datasets"] = dict(sorted(index["datasets"].items()))
        (staging / INDEX_FILE).unlink(missing_ok=True)
        write_json(staging / INDEX_FILE, index)
        _verify_tree(staging, index)
        if root.exists():
            _swap(staging, root)
        else:
            os.rename(staging, root)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return index


def _verify_tree(tree: Path, index: dict) -> None:
    """Every file ``index`` lists is in ``tree`` with its size and sha256."""
    for dataset_id, entry in index["datasets"].items():
        for relative, expected in entry["files"].items():
            path = tree / dataset_id / relative
            if not path.is_file() or path.stat().st_size != expected["size"] or sha256_of(path) != expected["sha256"]:
                raise DatasetIntegrityError(f"publishing failed: {dataset_id}/{relative} did not copy intact; the remote is unchanged")
