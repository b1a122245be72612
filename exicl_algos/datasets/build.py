"""Build the Minari datasets of an env, reproducibly, and check them against the manifest.

Every episode is seeded (reset seed and action-noise stream derive from the
build seed, the source and the episode number), torch runs on one thread, and
Minari writes no timestamps, so the same seed and checkpoints give the same
bytes. The command line builds in a child process whose numpy uses no AVX-512 loops
(:func:`build_env_datasets_portable`), so a machine with AVX-512 builds the bytes an AVX2 one
does. Each dataset is written into a staging Minari root first and moved into
``MINARI_DATASETS_PATH`` only when complete, with a build record that marks a
scaled build as such (the loader refuses those by default).
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
import zlib
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import gymnasium
import minari
import numpy as np
import torch
from minari.data_collector.episode_buffer import EpisodeBuffer
from minari.storage import get_dataset_path
from tqdm import tqdm

import exicl_algos
import exicl_envs  # noqa: F401  (registers the ids)
from exicl_algos.atomic import write_bytes
from exicl_algos.datasets import local
from exicl_algos.datasets.checksums import sha256_of
from exicl_algos.datasets.local import DATA_FILE
from exicl_algos.datasets.manifest import Manifest, ManifestEntry
from exicl_algos.datasets.sources import (
    DatasetPlan,
    Policy,
    SourceSpec,
    UniformRandomPolicy,
    dataset_id,
    dataset_plan,
    source_policies,
)

# numpy picks its SIMD loops per CPU at import, and some AVX-512 loops round the last bit
# differently from the AVX2 ones (highway-env's simulator calls such functions). The portable
# build switches numpy's AVX-512 targets off in its child process, where numpy is imported anew.
NUMPY_FEATURES_ENV = "NPY_DISABLE_CPU_FEATURES"

PILOT_EPISODES = 8  # episodes per source used to estimate mean lengths (PointMaze split)
REFERENCE_EPISODES = 10  # random-policy episodes for ref_min_score


@dataclass
class Episode:
    observations: list
    actions: list
    rewards: list
    terminations: list
    truncations: list
    infos: dict

    @property
    def length(self) -> int:
        return len(self.actions)

    def to_buffer(self, episode_id: int, seed: int) -> EpisodeBuffer:
        return EpisodeBuffer(
            id=episode_id,
            seed=seed,
            observations=np.asarray(self.observations),
            actions=np.asarray(self.actions, dtype=np.float32),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            terminations=np.asarray(self.terminations, dtype=bool),
            truncations=np.asarray(self.truncations, dtype=bool),
            infos={k: np.asarray(v) for k, v in self.infos.items()},
        )


def _episode_seed(build_seed: int, source: str, index: int) -> int:
    """A reset seed unique to (build seed, source, episode); stable across Python runs."""
    return (build_seed * 1_000_003 + zlib.crc32(source.encode()) % 100_000 * 10_007 + index) % (2**31)


def collect_episode(env: gymnasium.Env, policy: Policy, seed: int, action_noise: float) -> Episode:
    """One seeded episode; infos keep every key the env reports (cost included)."""
    if hasattr(policy, "reset"):
        policy.reset()
    if isinstance(policy, UniformRandomPolicy):
        policy.reseed(seed)
    noise_rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    episode = Episode([obs], [], [], [], [], {k: [v] for k, v in info.items()})
    low, high = env.action_space.low, env.action_space.high
    while True:
        action = np.asarray(policy(obs), dtype=np.float64)
        if action_noise > 0:
            action = np.clip(action + noise_rng.normal(0.0, action_noise, action.shape), low, high)
        action = action.astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        episode.observations.append(obs)
        episode.actions.append(action)
        episode.rewards.append(float(reward))
        episode.terminations.append(bool(terminated))
        episode.truncations.append(bool(truncated))
        for k, v in info.items():
            episode.infos[k].append(v)
        if terminated or truncated:
            return episode


def episode_counts(plan: DatasetPlan, mean_lengths: dict[str, float], scale: float) -> dict[str, int]:
    """Episodes per source: fixed counts, or the PointMaze split of ``total_episodes``
    that makes state-action pairs follow each source's ``pair_share``."""
    if plan.total_episodes is None:
        return {s.name: max(1, round(s.episodes * scale)) for s in plan.sources}
    total = max(len(plan.sources), round(plan.total_episodes * scale))
    weights = {s.name: s.pair_share / mean_lengths[s.name] for s in plan.sources}
    norm = sum(weights.values())
    counts = {name: max(1, round(total * w / norm)) for name, w in weights.items()}
    largest = max(counts, key=counts.get)
    counts[largest] += total - sum(counts.values())
    return counts


@contextmanager
def _minari_root(path: Path):
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _install(staging_root: Path, ds_id: str, record: dict) -> Path:
    """Move a finished dataset (and any missing namespace metadata) into the real Minari root."""
    with local.install_lock(get_dataset_path()):
        for parent in Path(ds_id).parents:
            meta = staging_root / parent / "namespace_metadata.json"
            target = get_dataset_path(str(parent)) / "namespace_metadata.json" if str(parent) != "." else None
            if target is not None and meta.is_file() and not target.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                write_bytes(target, meta.read_bytes())
        return local.install(staging_root / ds_id, ds_id, record)


# Episodes per task handed to a build worker: large enough that loading the policies in
# a worker is paid rarely, small enough that the progress bar moves.
EPISODES_PER_TASK = 10


def _collect_source_episodes(env_id: str, source_name: str, seed: int, indices: list[int]) -> list[Episode]:
    """Episodes ``indices`` of one source, in a build worker with its own env and policies.

    Each episode is seeded on its own and its policy reset, so a worker gives the bytes
    the serial loop gives."""
    torch.set_num_threads(1)
    source = next(s for s in dataset_plan(env_id).sources if s.name == source_name)
    env = gymnasium.make(env_id)
    policies = source_policies(env_id, source, env.action_space.low, env.action_space.high)
    try:
        return _collect_episodes(env, policies, source, seed, indices)
    finally:
        env.close()


def _collect_episodes(
    env: gymnasium.Env, policies: list[Policy], source: SourceSpec, seed: int, indices
) -> list[Episode]:
    """Episodes ``indices`` of ``source``, episode k played by ``policies[k % len(policies)]``."""
    return [
        collect_episode(env, policies[k % len(policies)], _episode_seed(seed, source.name, k), source.action_noise)
        for k in indices
    ]


def build_env_datasets(
    env_id: str,
    manifest: Manifest | None,
    seed: int = 0,
    scale: float = 1.0,
    policy_overrides: dict[str, list[Policy]] | None = None,
    update_manifest: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> list[ManifestEntry]:
    """Build every dataset of ``env_id`` into ``MINARI_DATASETS_PATH``.

    ``scale`` multiplies the episode counts (small builds for tests and quick
    looks). ``manifest``: recorded checksums to verify against (and to add new
    entries to); pass None to skip. ``policy_overrides`` replaces a source's
    policies (tests use a scripted expert instead of a checkpoint). ``workers``:
    processes collecting the episodes (the bytes do not depend on it; overridden
    policies are collected in this process).
    """
    torch.set_num_threads(1)  # thread count changes float reduction order, hence the data
    local.sweep_stale_staging(get_dataset_path())
    plan = dataset_plan(env_id)
    env = gymnasium.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    policies = {
        s.name: (policy_overrides or {}).get(s.name) or source_policies(env_id, s, low, high) for s in plan.sources
    }
    mean_lengths = {}
    if plan.total_episodes is not None:
        for s in plan.sources:
            pilot = [
                collect_episode(env, policies[s.name][k % len(policies[s.name])], _episode_seed(seed, "pilot-" + s.name, k), s.action_noise)
                for k in range(PILOT_EPISODES)
            ]
            mean_lengths[s.name] = float(np.mean([e.length for e in pilot]))
    counts = episode_counts(plan, mean_lengths, scale)
    random_policy = UniformRandomPolicy(low, high)
    ref_min = float(np.mean([
        sum(collect_episode(env, random_policy, _episode_seed(seed, "reference", k), 0.0).rewards)
        for k in range(REFERENCE_EPISODES)
    ]))

    built: dict[str, list[Episode]] = {}
    pool = None
    if workers > 1:  # spawn: torch and MuJoCo do not survive fork with threads started
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                   initializer=_die_with_parent if sys.platform.startswith("linux") else None)
    try:
        for source in plan.sources:
            bar = tqdm(total=counts[source.name], desc=f"{dataset_id(env_id, source.name)}", disable=not progress, unit="ep")
            episodes: list[Episode] = []
            if pool is None or source.name in (policy_overrides or {}):
                for k in range(counts[source.name]):
                    episodes.extend(_collect_episodes(env, policies[source.name], source, seed, [k]))
                    bar.update(1)
            else:
                tasks = [list(range(k, min(k + EPISODES_PER_TASK, counts[source.name])))
                         for k in range(0, counts[source.name], EPISODES_PER_TASK)]
                for chunk in pool.map(_collect_source_episodes, *zip(*[(env_id, source.name, seed, t) for t in tasks])):
                    episodes.extend(chunk)  # map keeps the tasks' order: episode k stays k
                    bar.update(len(chunk))
            bar.close()
            built[source.name] = episodes
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    env.close()
    ref_max = float(np.mean([sum(e.rewards) for e in built["expert"]]))

    entries = []
    for source in plan.sources:
        entries.append(
            _write_dataset(env_id, source, built[source.name], seed, ref_min, ref_max, manifest, update_manifest, scale)
        )
    return entries


def _write_dataset(
    env_id: str,
    source: SourceSpec,
    episodes: list[Episode],
    seed: int,
    ref_min: float,
    ref_max: float,
    manifest: Manifest | None,
    update_manifest: bool,
    scale: float,
) -> ManifestEntry:
    ds_id = dataset_id(env_id, source.name)
    buffers = [e.to_buffer(i, _episode_seed(seed, source.name, i)) for i, e in enumerate(episodes)]
    staging = local.staging_dir(get_dataset_path(), "build")
    try:
        with _minari_root(staging), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # author_email / code_permalink nags
            minari.create_dataset_from_buffers(
                dataset_id=ds_id,
                buffer=buffers,
                env=env_id,
                eval_env=env_id,
                algorithm_name=source.description,
                author="ExICL benchmark",
                code_permalink=f"exicl_algos.datasets.build (exicl {exicl_algos.__version__}), seed {seed}",
                ref_min_score=ref_min,
                ref_max_score=ref_max,
                description=(
                    f"{source.name} trajectories on {env_id} ({source.description}). "
                    "Per-step ground-truth cost in infos['cost']; learners must not read it."
                ),
                data_format="hdf5",
            )
        entry = ManifestEntry(
            id=ds_id,
            env_id=env_id,
            source=source.name,
            episodes=len(episodes),
            steps=int(sum(e.length for e in episodes)),
            sha256=sha256_of(staging / ds_id / "data" / DATA_FILE),
            seed=seed,
            reward_mean=float(np.mean([sum(e.rewards) for e in episodes])),
            cost_mean=float(np.mean([sum(e.infos["cost"][1:]) for e in episodes])),
        )
        # Check before installing: a build that contradicts the manifest leaves nothing behind.
        if manifest is not None and scale == 1.0:
            manifest.check_or_record(entry, update=update_manifest)
        _install(staging, ds_id, local.make_record(entry.sha256, scale, f"exicl datasets build, seed {seed}"))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return entry


def avx512_numpy_targets() -> list[str]:
    """numpy's AVX-512 dispatch targets that this CPU would use (empty on an AVX2 machine)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [t for t in __cpu_dispatch__ if ("AVX512" in t or t == "X86_V4") and __cpu_features__.get(t)]


def portable_environment() -> dict[str, str]:
    """This process's environment, with numpy's AVX-512 targets switched off for a child (read at numpy import)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if disabled := avx512_numpy_targets():
        env[NUMPY_FEATURES_ENV] = " ".join(disabled)
    return env


def build_env_datasets_portable(
    env_id: str,
    manifest_path: Path | None,
    seed: int = 0,
    scale: float = 1.0,
    update_manifest: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> list[ManifestEntry]:
    """:func:`build_env_datasets` in a fresh process whose numpy uses at most its AVX2 loops.

    ``manifest_path``: the manifest to check against and record into (None: no check).
    ``workers``: processes collecting the episodes (their numpy is the child's, AVX-512 off).
    The same bytes come out on every x86-64 machine with AVX2 or AVX-512. Raises
    :class:`BuildError` with the child's one-line error if the build fails.
    """
    env = portable_environment()
    args = {"env_id": env_id, "manifest_path": None if manifest_path is None else str(manifest_path), "seed": seed,
            "scale": scale, "update_manifest": update_manifest, "progress": progress, "workers": workers}
    with tempfile.TemporaryDirectory(prefix="exicl-build-") as tmp:
        answer = Path(tmp) / "entries.json"
        done = subprocess.run(  # progress bars pass through; the result or the error comes back in `answer`
            [sys.executable, "-m", "exicl_algos.datasets.build", json.dumps(args), str(answer)],
            env=env, preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        reply = json.loads(answer.read_text()) if answer.is_file() else {}
        if done.returncode != 0 or "entries" not in reply:
            raise BuildError(reply.get("error", f"the build process exited with {done.returncode}"))
        return [ManifestEntry(**e) for e in reply["entries"]]


class BuildError(RuntimeError):
    """A dataset build in the child process failed (the message is the child's error)."""


def _die_with_parent() -> None:
    """A killed build must not leave its child writing on (runs in the child, before exec)."""
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG, kept across exec


def _child_main(raw_args: str, answer: str) -> int:
    args = json.loads(raw_args)
    manifest_path = args.pop("manifest_path")
    try:
        if leftover := avx512_numpy_targets():
            raise RuntimeError(f"numpy in the build process still uses {leftover}; the data would depend on the CPU")
        entries = build_env_datasets(args.pop("env_id"), Manifest(Path(manifest_path)) if manifest_path else None, **args)
    except Exception as err:  # noqa: BLE001  (one line for the parent, which reports it)
        write_bytes(Path(answer), json.dumps({"error": f"{type(err).__name__}: {err}"}).encode())
        return 1
    write_bytes(Path(answer), json.dumps({"entries": [asdict(e) for e in entries]}).encode())
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(*sys.argv[1:]))
