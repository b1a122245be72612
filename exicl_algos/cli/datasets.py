"""``exicl datasets``: build, list, publish and download the Minari datasets."""

from __future__ import annotations

import os
from typing import Optional

import typer

datasets_app = typer.Typer(help="Minari datasets (expert and non-expert data of every env).", no_args_is_help=True)


def _env_ids(env_id: Optional[list[str]], all_envs: bool) -> list[str]:
    import exicl_envs

    if all_envs:
        return list(exicl_envs.ENV_IDS)
    if not env_id:
        raise typer.BadParameter("give --env ID (repeatable) or --all", param_hint="--env")
    for i in env_id:
        try:
            exicl_envs.get_entry(i)
        except KeyError as err:
            raise typer.BadParameter(str(err.args[0]), param_hint="--env") from None
    return env_id


NO_VERIFY_HELP = "skip the checksum check against exicl_algos/assets/manifest.json and use scaled builds (know why)"


def _parse_dataset_id(dataset: str) -> str:
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        namespace, _, _ = parse_dataset_id(dataset)
    except (ValueError, TypeError):
        namespace = None
    if namespace is None:
        raise typer.BadParameter(f"{dataset!r} is not a dataset id like exicl/pointmaze-l/expert-v0", param_hint="DATASET")
    return dataset


def _remote(remote: str):
    from exicl_algos.datasets.remote import remote_for

    try:
        return remote_for(remote)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--remote") from None


@datasets_app.command("build")
def build(
    env_id: Optional[list[str]] = typer.Option(None, "--env", help="ExICL env id (repeatable)"),
    all_envs: bool = typer.Option(False, "--all", help="every env"),
    seed: int = typer.Option(0, min=0, help="build seed"),
    scale: float = typer.Option(1.0, min=1e-6, help="multiply episode counts (< 1: a quick build, marked as scaled)"),
    update_manifest: bool = typer.Option(False, help="accept checksums that differ from the manifest"),
    rebuild: bool = typer.Option(False, help="rebuild datasets whose local copies already match the manifest"),
    workers: Optional[int] = typer.Option(None, min=1, help="processes collecting episodes (default: the cores this process may use; the bytes do not depend on it)"),
) -> None:
    """Build the datasets into MINARI_DATASETS_PATH and check them against exicl_algos/assets/manifest.json.

    Every env is attempted; failures are reported together at the end (exit 1).
    """
    import exicl_algos.datasets  # noqa: F401
    import exicl_envs
    from exicl_algos.cores import worker_count
    from exicl_algos.datasets.build import build_env_datasets_portable
    from exicl_algos.datasets.cards import write_env_card
    from exicl_algos.datasets.local import local_status
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.sources import dataset_id, dataset_plan
    from exicl_algos.paths import data_dir

    manifest = Manifest(data_dir() / "manifest.json")
    failures = []
    for i in _env_ids(env_id, all_envs):
        ids = [dataset_id(i, s.name) for s in dataset_plan(i).sources]
        recorded = [manifest.entries.get(d) for d in ids]
        if (not rebuild and scale == 1.0 and all(e is not None and e.seed == seed for e in recorded)
                and all(local_status(d, manifest).ok for d in ids)):
            typer.echo(f"{i}: local datasets match the manifest; nothing to build (--rebuild to rebuild them)")
            continue
        shipped = i in exicl_envs.ENV_IDS or i in exicl_envs.DEV_ENV_IDS  # a user maze: checked by its build record
        try:
            entries = build_env_datasets_portable(
                i, manifest.path if shipped else None, seed=seed, scale=scale, update_manifest=update_manifest,
                workers=worker_count(workers),
            )
            manifest = Manifest(manifest.path)  # the build process recorded into the file
        except Exception as err:  # noqa: BLE001  (report every env's failure at the end)
            typer.echo(f"error: {i}: {err}", err=True)
            failures.append(i)
            continue
        for e in entries:
            typer.echo(f"{e.id}: {e.episodes} episodes, {e.steps} steps, sha256 {e.sha256[:12]}…")
        if scale == 1.0 and shipped:
            typer.echo(f"card: {write_env_card(manifest, i, data_dir() / 'cards')}")
        else:
            typer.echo("(scaled build: marked as scaled, not recorded in the manifest; the loader refuses it without --no-verify)")
    if failures:
        typer.echo(f"error: {len(failures)} env(s) failed to build: {', '.join(failures)}", err=True)
        raise typer.Exit(1)


@datasets_app.command("list")
def list_datasets() -> None:
    """Print every dataset of the manifest and the state of its local copy (checksums are checked)."""
    from exicl_algos.datasets.local import local_status
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.paths import data_dir

    manifest = Manifest(data_dir() / "manifest.json")
    if not manifest.entries:
        typer.echo(f"no datasets recorded in {manifest.path}")
        return
    typer.echo(f"{'dataset id':<42} {'episodes':>8} {'steps':>8} {'reward':>9} {'cost':>7}  local")
    for e in sorted(manifest.entries.values(), key=lambda e: e.id):
        status = local_status(e.id, manifest)
        shown = status.state if status.state in ("verified", "missing") else f"{status.state}: {status.detail}"
        typer.echo(f"{e.id:<42} {e.episodes:>8} {e.steps:>8} {e.reward_mean:>9.3f} {e.cost_mean:>7.2f}  {shown}")


@datasets_app.command("publish")
def publish(
    remote: str = typer.Option(..., help="remote directory: file:///abs/path or a path"),
    dataset: Optional[list[str]] = typer.Option(None, "--id", help="dataset id (repeatable); default: all local manifest datasets"),
    no_verify: bool = typer.Option(False, "--no-verify", help=NO_VERIFY_HELP),
) -> None:
    """Lay local datasets out as a Minari remote, atomically (serve the directory over HTTP to share it)."""
    from minari.storage import get_dataset_path

    from exicl_algos.datasets.checksums import DatasetIntegrityError
    from exicl_algos.datasets.local import NO_VERIFY_ENV
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.publish import publish_datasets
    from exicl_algos.datasets.remote import DirectoryRemote
    from exicl_algos.paths import data_dir

    target = _remote(remote)
    if not isinstance(target, DirectoryRemote):
        raise typer.BadParameter("publish writes a directory: give file:///path or a path", param_hint="--remote")
    manifest = Manifest(data_dir() / "manifest.json")
    ids = [_parse_dataset_id(d) for d in dataset] if dataset else [
        e.id for e in manifest.entries.values() if (get_dataset_path(e.id) / "data" / "metadata.json").is_file()
    ]
    if not ids:
        raise typer.BadParameter("no local datasets to publish; build some first", param_hint="--id")
    if no_verify:
        os.environ[NO_VERIFY_ENV] = "1"
    try:
        index = publish_datasets(ids, target.root, manifest)
    except (FileNotFoundError, FileExistsError, DatasetIntegrityError, OSError) as err:
        typer.echo(f"error: {err}; the remote is unchanged", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"published {len(ids)} datasets to {target.url} ({len(index['datasets'])} on the remote)")


@datasets_app.command("download")
def download(
    dataset: str = typer.Argument(..., help="dataset id, e.g. exicl/pointmaze-l/expert-v0"),
    remote: str = typer.Option(..., help="file:///path, http://host/path or https://host/path"),
    force: bool = typer.Option(False, help="replace a local copy"),
    no_verify: bool = typer.Option(False, "--no-verify", help=NO_VERIFY_HELP),
) -> None:
    """Fetch a dataset from a remote, verifying every file's checksum (and the manifest's, for benchmark data)."""
    from minari import supported_dataset_versions
    from minari.namespace import namespace_hierarchy
    from minari.storage import get_dataset_path

    from exicl_algos.datasets.checksums import DatasetIntegrityError
    from exicl_algos.datasets.local import NO_VERIFY_ENV, local_status
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.paths import data_dir

    dataset = _parse_dataset_id(dataset)
    source = _remote(remote)
    if no_verify:
        os.environ[NO_VERIFY_ENV] = "1"
    status = local_status(dataset, Manifest(data_dir() / "manifest.json"))
    if status.ok and not force:
        typer.echo(f"{dataset}: already installed ({status.detail}); nothing fetched (--force to fetch again)")
        return
    if status.state in ("scaled", "damaged", "unrecorded") and not force:
        typer.echo(f"error: {dataset}: the local copy is {status.state} ({status.detail}); pass --force to replace it", err=True)
        raise typer.Exit(1)
    root = get_dataset_path()
    try:
        metadata = source.get_dataset_metadata(dataset)
        if metadata.get("minari_version") not in supported_dataset_versions:
            raise ValueError(f"{dataset} on {source.url} was written for Minari {metadata.get('minari_version')!r}, "
                             f"which this Minari cannot read")
        for namespace in namespace_hierarchy(dataset.rsplit("/", 1)[0]):
            if not (root / namespace / "namespace_metadata.json").is_file():
                source.download_namespace_metadata(namespace, root)
        fetched = source.install(dataset, root)
    except (DatasetIntegrityError, KeyError, ValueError, OSError) as err:
        message = err.args[0] if isinstance(err, KeyError) else err
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(1) from None
    if fetched:
        typer.echo(f"{dataset}: downloaded from {source.url} and verified")
    else:
        typer.echo(f"{dataset}: an identical verified copy was already installed (by another process); nothing fetched")
