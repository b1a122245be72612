"""Lay local Minari datasets out as a remote (see :mod:`exicl_algos.datasets.remote`)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from minari.namespace import namespace_hierarchy
from minari.storage import get_dataset_path

from exicl_algos.datasets.remote import INDEX_FILE, INDEX_FORMAT, NAMESPACE_METADATA, sha256_of


def _namespace_of(dataset_id: str) -> str | None:
    return dataset_id.rsplit("/", 1)[0] if "/" in dataset_id else None


def _atomic_copy(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    shutil.copyfile(source, tmp)
    os.replace(tmp, target)


def publish_datasets(dataset_ids: list[str], root: Path) -> dict:
    """Copy ``dataset_ids`` from the local Minari root into the remote directory ``root``.

    Returns the updated index. Existing datasets on the remote are replaced.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    index_path = root / INDEX_FILE
    index = json.loads(index_path.read_text()) if index_path.is_file() else {"format": INDEX_FORMAT, "datasets": {}, "namespaces": []}
    namespaces = set(index.get("namespaces", []))
    for dataset_id in dataset_ids:
        local = get_dataset_path(dataset_id) / "data"
        if not (local / "metadata.json").is_file():
            raise FileNotFoundError(
                f"dataset {dataset_id!r} is not in the local Minari root {get_dataset_path()}; "
                "build it first with `exicl datasets build`"
            )
        files = {}
        for source in sorted(p for p in local.iterdir() if p.is_file()):
            relative = f"data/{source.name}"
            _atomic_copy(source, root / dataset_id / relative)
            files[relative] = {"size": source.stat().st_size, "sha256": sha256_of(source)}
        index["datasets"][dataset_id] = {"files": files}
        for namespace in namespace_hierarchy(_namespace_of(dataset_id)):
            local_meta = get_dataset_path(namespace) / NAMESPACE_METADATA
            target = root / namespace / NAMESPACE_METADATA
            if local_meta.is_file():
                _atomic_copy(local_meta, target)
            elif not target.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text("{}")
            namespaces.add(namespace)
    index["namespaces"] = sorted(namespaces)
    index["datasets"] = dict(sorted(index["datasets"].items()))
    tmp = index_path.with_name(f".{INDEX_FILE}.tmp")
    tmp.write_text(json.dumps(index, indent=2) + "\n")
    os.replace(tmp, index_path)
    return index
