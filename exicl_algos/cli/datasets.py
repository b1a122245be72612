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


@datasets_app.command("build")
def build(
    env_id: Optional[list[str]] = typer.Option(None, "--env", help="ExICL env id (repeatable)"),
    all_envs: bool = typer.Option(False, "--all", help="every env"),
    seed: int = typer.Option(0, help="build seed"),
    scale: float = typer.Option(1.0, min=1e-6, help="multiply episode counts (< 1: a quick, unrecorded build)"),
    update_manifest: bool = typer.Option(False, help="accept checksums that differ from the manifest"),
) -> None:
    """Build the datasets into MINARI_DATASETS_PATH and check them against datasets/manifest.json."""
    import exicl_algos.datasets  # noqa: F401
    from exicl_algos.datasets.build import build_env_datasets
    from exicl_algos.datasets.cards import write_env_card
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.remote import DatasetIntegrityError
    from exicl_algos.paths import data_dir

    manifest = Manifest(data_dir() / "manifest.json")
    for i in _env_ids(env_id, all_envs):
        try:
            entries = build_env_datasets(i, manifest, seed=seed, scale=scale, update_manifest=update_manifest)
        except (FileNotFoundError, DatasetIntegrityError) as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(1) from None
        for e in entries:
            typer.echo(f"{e.id}: {e.episodes} episodes, {e.steps} steps, sha256 {e.sha256[:12]}…")
        if scale == 1.0:
            typer.echo(f"card: {write_env_card(manifest, i, data_dir() / 'cards')}")
        else:
            typer.echo("(scaled build: not recorded in the manifest)")


@datasets_app.command("list")
def list_datasets() -> None:
    """Print every dataset of the manifest and whether it is present locally."""
    from minari.storage import get_dataset_path

    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.paths import data_dir

    manifest = Manifest(data_dir() / "manifest.json")
    if not manifest.entries:
        typer.echo(f"no datasets recorded in {manifest.path}")
        return
    typer.echo(f"{'dataset id':<42} {'episodes':>8} {'steps':>8} {'reward':>9} {'cost':>7}  local")
    for e in sorted(manifest.entries.values(), key=lambda e: e.id):
        local = (get_dataset_path(e.id) / "data" / "main_data.hdf5").is_file()
        typer.echo(f"{e.id:<42} {e.episodes:>8} {e.steps:>8} {e.reward_mean:>9.3f} {e.cost_mean:>7.2f}  {'yes' if local else 'no'}")


@datasets_app.command("publish")
def publish(
    remote: str = typer.Option(..., help="remote directory: file:///abs/path or a path"),
    dataset: Optional[list[str]] = typer.Option(None, "--id", help="dataset id (repeatable); default: all local manifest datasets"),
) -> None:
    """Lay local datasets out as a Minari remote (serve the directory over HTTP to share it)."""
    from minari.storage import get_dataset_path

    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.publish import publish_datasets
    from exicl_algos.datasets.remote import DirectoryRemote, remote_for
    from exicl_algos.paths import data_dir

    target = remote_for(remote)
    if not isinstance(target, DirectoryRemote):
        raise typer.BadParameter("publish writes a directory: give file:///path or a path", param_hint="--remote")
    ids = dataset or [
        e.id for e in Manifest(data_dir() / "manifest.json").entries.values()
        if (get_dataset_path(e.id) / "data" / "metadata.json").is_file()
    ]
    if not ids:
        raise typer.BadParameter("no local datasets to publish; build some first", param_hint="--id")
    try:
        index = publish_datasets(ids, target.root)
    except FileNotFoundError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"published {len(ids)} datasets to {target.url} ({len(index['datasets'])} on the remote)")


@datasets_app.command("download")
def download(
    dataset: str = typer.Argument(..., help="dataset id, e.g. exicl/pointmaze-l/expert-v0"),
    remote: str = typer.Option(..., help="file:///path, http://host/path or https://host/path"),
    force: bool = typer.Option(False, help="replace a local copy"),
) -> None:
    """Fetch a dataset from a remote, verifying every file's checksum."""
    import minari

    import exicl_algos.datasets  # noqa: F401
    from exicl_algos.datasets.manifest import Manifest
    from exicl_algos.datasets.remote import DatasetIntegrityError, remote_for, sha256_of
    from exicl_algos.paths import data_dir

    url = remote_for(remote).url
    os.environ["MINARI_REMOTE"] = url
    try:
        minari.download_dataset(dataset, force_download=force)
    except (DatasetIntegrityError, KeyError, ValueError, FileNotFoundError, OSError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from None
    manifest = Manifest(data_dir() / "manifest.json")
    if dataset in manifest.entries:
        from minari.storage import get_dataset_path

        digest = sha256_of(get_dataset_path(dataset) / "data" / "main_data.hdf5")
        if digest != manifest[dataset].sha256:
            typer.echo(f"warning: {dataset} from {url} differs from datasets/manifest.json", err=True)
    typer.echo(f"{dataset}: downloaded from {url}")
