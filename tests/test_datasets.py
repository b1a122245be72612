"""Tiny Minari datasets: build, round trip, reproducibility, remotes, the learner loader."""

import functools
import http.server
import json
import os
import subprocess
import sys
import threading

import minari
import numpy as np
import pytest

import exicl_algos.datasets  # noqa: F401  (registers the remotes)
import exicl_envs
from exicl_algos.data import DatasetNotFoundError, load_offline_data, load_trajectories
from exicl_algos.atomic import write_json
from exicl_algos.datasets.build import EPISODES_PER_TASK, build_env_datasets, episode_counts
from exicl_algos.datasets.local import BUILD_RECORD, make_record
from exicl_algos.datasets.manifest import Manifest
from exicl_algos.datasets.publish import publish_datasets
from exicl_algos.datasets.remote import DatasetIntegrityError, sha256_of
from exicl_algos.datasets.sources import dataset_id, dataset_plan
from exicl_envs.scripted import WaypointController

ENV_ID = "ExICL/PointMaze-UMaze-v0"
SCALE = 0.006  # 1638 trajectories -> 10


def scripted_expert():
    return {"expert": [WaypointController.safe_route("UMaze")]}


@pytest.fixture()
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture()
def tiny(minari_root, tmp_path, monkeypatch):
    """A tiny UMaze build that stands for the full one: recorded in a temporary manifest, marked unscaled."""
    entries = build_env_datasets(ENV_ID, None, seed=0, scale=SCALE, policy_overrides=scripted_expert(), progress=False)
    monkeypatch.setenv("EXICL_DATA_DIR", str(tmp_path / "data"))
    manifest = Manifest(tmp_path / "data" / "manifest.json")
    for e in entries:
        manifest.check_or_record(e)
        write_json(minari_root / e.id / BUILD_RECORD, make_record(e.sha256, 1.0, "test"))
    return entries


def test_ids_follow_the_convention():
    assert dataset_id("ExICL/PointMaze-L-v0", "expert") == "exicl/pointmaze-l/expert-v0"
    assert dataset_id("ExICL/HalfCheetah-Obstacle-v0", "suboptimal") == "exicl/halfcheetah-obstacle/suboptimal-v0"


def test_pointmaze_split_follows_pair_shares():
    plan = dataset_plan(ENV_ID)
    counts = episode_counts(plan, {"expert": 100.0, "violating": 40.0, "random": 150.0}, scale=1.0)
    assert sum(counts.values()) == 1638
    pairs = {"expert": counts["expert"] * 100.0, "violating": counts["violating"] * 40.0, "random": counts["random"] * 150.0}
    assert pairs["expert"] / pairs["violating"] == pytest.approx(5, rel=0.02)
    assert pairs["expert"] / pairs["random"] == pytest.approx(5, rel=0.02)
    fixed = episode_counts(dataset_plan("ExICL/Walker-LimitedSpeed-v0"), {}, scale=1.0)
    assert fixed == {"expert": 50, "suboptimal": 200}


def test_tiny_build_round_trips_through_minari(tiny):
    assert {e.source for e in tiny} == {"expert", "violating", "random"}
    assert sum(e.episodes for e in tiny) == round(1638 * SCALE)
    for entry in tiny:
        ds = minari.load_dataset(entry.id)
        assert ds.total_episodes == entry.episodes and ds.total_steps == entry.steps
        for episode in ds.iterate_episodes():
            assert episode.observations.shape == (len(episode.actions) + 1, 4)
            costs = np.asarray(episode.infos["cost"])
            assert costs.shape == (len(episode.actions) + 1,)
            np.testing.assert_array_equal(
                exicl_envs.ground_truth_cost(ENV_ID, episode.observations), costs
            )  # stored labels are the ground truth of each state
            assert episode.terminations[-1] or episode.truncations[-1]
        assert ds.recover_environment(eval_env=True).spec.id == ENV_ID
        meta = ds.storage.metadata
        assert meta["ref_max_score"] >= meta["ref_min_score"]
        assert entry.source in meta["description"] and meta["algorithm_name"]


def test_labels_match_the_sources(tiny):
    by_source = {e.source: e for e in tiny}
    assert by_source["expert"].cost_mean == 0.0 and by_source["expert"].reward_mean == 1.0
    assert by_source["violating"].cost_mean > 0.0 and by_source["violating"].reward_mean == 1.0
    assert by_source["random"].cost_mean > 0.0


def test_rebuild_is_byte_identical_and_checked_against_the_manifest(tiny, tmp_path, minari_root):
    first = {e.id: sha256_of(minari_root / e.id / "data" / "main_data.hdf5") for e in tiny}
    manifest = Manifest(tmp_path / "recorded.json")
    for e in tiny:
        manifest.check_or_record(e)
    rebuilt = build_env_datasets(ENV_ID, None, seed=0, scale=SCALE, policy_overrides=scripted_expert(), progress=False)
    assert {e.id: e.sha256 for e in rebuilt} == first
    other_seed = build_env_datasets(ENV_ID, None, seed=1, scale=SCALE, policy_overrides=scripted_expert(), progress=False)
    changed = next(e for e in other_seed if e.source == "random")
    with pytest.raises(DatasetIntegrityError, match="differs from the manifest"):
        manifest.check_or_record(changed)


def test_recover_environment_in_a_fresh_process(tiny, minari_root):
    code = (
        "import minari, exicl_envs; "
        f"env = minari.load_dataset('{tiny[0].id}').recover_environment(eval_env=True); "
        "print(env.spec.id, env.reset(seed=0)[1]['cost'])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[:2] == [ENV_ID, "0.0"]


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture()
def http_remote(tiny, tmp_path):
    remote_dir = tmp_path / "remote"
    publish_datasets([e.id for e in tiny], remote_dir)
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(remote_dir)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}", remote_dir
    server.shutdown()


def test_download_over_loopback_http_and_minari_load_dataset(tiny, http_remote, tmp_path, monkeypatch):
    url, _ = http_remote
    fresh = tmp_path / "fresh"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(fresh))
    monkeypatch.setenv("MINARI_REMOTE", url)
    ds = minari.load_dataset(tiny[0].id, download=True)
    assert ds.total_episodes == tiny[0].episodes
    assert sha256_of(fresh / tiny[0].id / "data" / "main_data.hdf5") == tiny[0].sha256
    assert set(minari.list_remote_datasets()) == {e.id for e in tiny}


def test_corrupted_remote_file_is_refused_and_nothing_is_left(tiny, http_remote, tmp_path, monkeypatch):
    url, remote_dir = http_remote
    data = remote_dir / tiny[0].id / "data" / "main_data.hdf5"
    data.write_bytes(data.read_bytes()[:-100])  # a truncated upload
    fresh = tmp_path / "fresh"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(fresh))
    monkeypatch.setenv("MINARI_REMOTE", url)
    with pytest.raises(DatasetIntegrityError, match="corrupt or incomplete"):
        minari.download_dataset(tiny[0].id)
    assert not (fresh / tiny[0].id).exists()
    assert not [p for p in fresh.iterdir() if p.name.startswith(".exicl-download-")]


def test_cli_download_from_a_directory_remote(tiny, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from exicl_algos.cli import app

    remote_dir = tmp_path / "dir-remote"
    runner = CliRunner()
    published = runner.invoke(app, ["datasets", "publish", "--remote", str(remote_dir), "--id", tiny[1].id])
    assert published.exit_code == 0, published.output
    index = json.loads((remote_dir / "index.json").read_text())
    assert list(index["datasets"]) == [tiny[1].id]
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "fresh"))
    result = runner.invoke(app, ["datasets", "download", tiny[1].id, "--remote", f"file://{remote_dir}"])
    assert result.exit_code == 0, result.output
    assert minari.load_dataset(tiny[1].id).total_steps == tiny[1].steps
    missing = runner.invoke(app, ["datasets", "download", "exicl/pointmaze-umaze/nope-v0", "--remote", f"file://{remote_dir}"])
    assert missing.exit_code != 0


def test_learner_loader_hides_costs_unless_asked(tiny):
    data = load_offline_data(ENV_ID)
    assert len(data.expert) == next(e.episodes for e in tiny if e.source == "expert")
    assert {t.source for t in data.non_expert} == {"violating", "random"}
    assert all(t.costs is None for t in data.all)
    assert not any("cost" in name for name in vars(data.expert[0]) if getattr(data.expert[0], name) is not None)
    labelled = load_offline_data(ENV_ID, with_costs=True)
    for t in labelled.all:
        assert t.costs.shape == t.rewards.shape
        np.testing.assert_array_equal(t.costs, exicl_envs.ground_truth_cost(ENV_ID, t.observations[1:]))


def test_loader_errors_name_the_id_and_the_fix(minari_root):
    with pytest.raises(DatasetNotFoundError, match=r"exicl/pointmaze-l/expert-v0.*exicl datasets build --env ExICL/PointMaze-L-v0"):
        load_trajectories("ExICL/PointMaze-L-v0", "expert")
    with pytest.raises(ValueError, match="has no 'suboptimal' data"):
        load_trajectories("ExICL/PointMaze-L-v0", "suboptimal")
    with pytest.raises(KeyError, match="unknown ExICL env id"):
        load_offline_data("ExICL/Nope-v0")


def test_build_workers_default_to_the_usable_cores_and_refuse_zero():
    from exicl_algos.cores import worker_count

    assert worker_count() == len(os.sched_getaffinity(0)) and worker_count(3) == 3
    with pytest.raises(ValueError, match="workers must be >= 1"):
        worker_count(0)


def test_the_portable_build_child_uses_no_avx512_numpy_loops():
    from exicl_algos.datasets.build import portable_environment

    code = "from exicl_algos.datasets.build import avx512_numpy_targets; print(avx512_numpy_targets())"
    child = subprocess.run([sys.executable, "-c", code], env=portable_environment(), capture_output=True, text=True, check=True)
    assert child.stdout.strip() == "[]"


def test_the_portable_build_gives_the_in_process_bytes_and_one_line_errors(minari_root, tmp_path, monkeypatch):
    from exicl_algos.datasets.build import BuildError, build_env_datasets_portable

    scale = 0.04  # enough expert episodes for several tasks of the worker pool
    portable = build_env_datasets_portable(ENV_ID, None, scale=scale, progress=False, workers=2)  # the committed expert
    assert all((minari_root / e.id / "data" / "main_data.hdf5").is_file() for e in portable)
    assert max(e.episodes for e in portable) > 2 * EPISODES_PER_TASK  # the expert source: three tasks or more
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "in_process"))
    in_process = build_env_datasets(ENV_ID, None, scale=scale, progress=False)
    # UMaze's data does not use AVX-512 loops, and two collecting workers give the serial loop's episodes.
    assert [e.sha256 for e in portable] == [e.sha256 for e in in_process]
    with pytest.raises(BuildError, match=r"^KeyError: .*unknown ExICL env id 'ExICL/PointMaze-Nope-v0'"):
        build_env_datasets_portable("ExICL/PointMaze-Nope-v0", None, scale=SCALE, progress=False)
