"""Leaderboard jobs: one (env, method, seed) each, trained and scored into a results store.

Store layout (``runs_root``)::

    <env-slug>/<method>/seed_<s>/           the method's run directory (resumable)
    <env-slug>/<method>/seed_<s>/evaluation.json   the scored result, written last

A job whose ``evaluation.json`` exists with the same evaluation settings is
done and is skipped, so an interrupted leaderboard resumes where it stopped.
The pseudo-method ``expert`` scores the committed expert checkpoint (the
reference row); it trains nothing.

With ``--exploration-baselines``, every finished ExICL job also gets the exploration
baselines of paper Fig. 4 in ``<run>/exploration_baselines/`` (made once; a run that
has them keeps them) and its exploration comparison (:func:`run_exploration_jobs`).
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

from tqdm import tqdm

from exicl_algos.atomic import write_json
from exicl_algos.checkpoints import CheckpointError, read_json
from exicl_algos.methods import RunConfigError
from exicl_algos.protocol import REPORT_EVAL_SEED, REPORT_SEEDS, report_seeds
from exicl_envs.registry import ENV_IDS, get_entry

SUITES: dict[str, tuple[str, ...]] = {
    "pointmaze": tuple(i for i in ENV_IDS if get_entry(i).suite == "pointmaze"),
    "mujoco": tuple(i for i in ENV_IDS if get_entry(i).suite == "mujoco"),
    "highway": tuple(i for i in ENV_IDS if get_entry(i).suite == "highway"),
}
SUITES["all"] = tuple(ENV_IDS)

# Evaluation episodes per suite (paper protocol; --quick uses QUICK_EPISODES).
PAPER_EPISODES = {"pointmaze": 100, "mujoco": 10, "highway": 100}
QUICK_EPISODES = {"pointmaze": 20, "mujoco": 10, "highway": 10}  # MuJoCo: 2 episodes of 1000 steps said too little
EXPERT = "expert"


@dataclass(frozen=True)
class Job:
    """One cell of the leaderboard, for one seed."""

    env_id: str  # ExICL env id
    method: str  # a name in exicl_algos.methods.METHODS, or "expert"
    seed: int  # training seed (evaluation episodes use seeds eval_seed, eval_seed + 1, ...)
    profile: str  # "quick" or "paper"
    episodes: int  # evaluation episodes
    eval_seed: int = REPORT_EVAL_SEED  # first evaluation episode seed (the report resets, exicl_algos.protocol)
    expert_episodes: int | None = None  # the scarce-expert track: train on this many expert trajectories (None: all)

    def run_dir(self, runs_root: Path) -> Path:
        track = "" if self.expert_episodes is None or self.method == EXPERT else f"_experts_{self.expert_episodes}"
        return Path(runs_root) / get_entry(self.env_id).slug / self.method / f"seed_{self.seed}{track}"

    def settings(self) -> dict:
        settings = asdict(self)
        if self.expert_episodes is None:  # as jobs were stored before the scarce-expert track
            del settings["expert_episodes"]
        return settings


def suite_jobs(suite: str, methods: list[str], seeds: int, quick: bool, **options) -> list[Job]:
    """Every job of a suite: methods x envs x seeds, plus one expert job per env.

    ``options`` as :func:`env_jobs`: ``include_expert``, ``episodes`` (default: the suite's
    paper or quick count, :data:`PAPER_EPISODES` / :data:`QUICK_EPISODES`) and
    ``expert_episodes``.
    """
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; choose one of {', '.join(SUITES)}")
    return env_jobs(SUITES[suite], methods, seeds, quick, **options)


def env_jobs(
    env_ids: tuple[str, ...] | list[str],
    methods: list[str],
    seeds: int,
    quick: bool,
    include_expert: bool = True,
    episodes: int | None = None,
    expert_episodes: int | None = None,
) -> list[Job]:
    """:func:`suite_jobs` for any envs (a development or user maze too), on the report seeds
    ``0 .. seeds - 1`` and resets from :data:`~exicl_algos.protocol.REPORT_EVAL_SEED`.
    ``expert_episodes``: every method trains on that many expert trajectories (the expert
    row still scores the expert itself)."""
    for env_id in env_ids:
        try:
            get_entry(env_id)
        except KeyError as err:
            raise ValueError(err.args[0]) from None
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if expert_episodes is not None and expert_episodes < 1:
        raise ValueError(f"expert_episodes must be >= 1, got {expert_episodes}")
    from exicl_algos.methods import get_method

    for m in methods:
        get_method(m)
    profile = "quick" if quick else "paper"
    jobs = []
    for env_id in env_ids:
        n = episodes or (QUICK_EPISODES if quick else PAPER_EPISODES)[get_entry(env_id).suite]
        if include_expert:
            jobs.append(Job(env_id, EXPERT, REPORT_SEEDS[0], profile, n))
        jobs += [
            Job(env_id, m, s, profile, n, expert_episodes=expert_episodes) for m in methods for s in report_seeds(seeds)
        ]
    return jobs


def load_result(job: Job, runs_root: Path) -> dict | None:
    """The stored result of ``job`` if it was scored with the same settings."""
    path = job.run_dir(runs_root) / "evaluation.json"
    if not path.is_file():
        return None
    try:
        stored = read_json(path)
    except CheckpointError:  # a damaged score is only a cache: score the job again
        return None
    if stored.get("job") != job.settings():
        return None
    return stored if job.method == EXPERT or run_is_current(job, runs_root) else None


def run_is_current(job: Job, runs_root: Path) -> bool:
    """Whether the job's stored run was made with the config the method gives this job now (a run
    of older code or other settings is not the job's, whatever its ``evaluation.json`` says)."""
    from exicl_algos.methods import get_method

    path = job.run_dir(runs_root) / "config.json"
    if not path.is_file():
        return False
    try:
        recorded = read_json(path)
    except CheckpointError:
        return False
    method = get_method(job.method)
    expected = method.config_fn()(job.env_id, job.profile, job.seed, job.expert_episodes)
    return method.complete_fn()(recorded) == json.loads(json.dumps(expected))


def run_job(job: Job, runs_root: Path, threads: int = 1) -> dict:
    """Train (resuming if interrupted) and score one job; returns its stored result."""
    import torch

    torch.set_num_threads(threads)
    out = job.run_dir(runs_root)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    if job.method == EXPERT:
        result = _evaluate_expert(job)
    else:
        from exicl_algos.methods import evaluate_run_dir, get_method, read_run

        method = get_method(job.method)
        if (out / "config.json").is_file() and not run_is_current(job, runs_root):
            raise RunConfigError(
                f"{out} holds a run made with another config (older code, or other settings); "
                "delete it to train this job anew, or use another --runs"
            )
        try:
            read_run(out)
        except FileNotFoundError:
            method.train_fn()(job.env_id, job.profile, job.seed, out, progress=False, expert_episodes=job.expert_episodes)
        result = evaluate_run_dir(out, job.episodes, job.eval_seed)
    result = {**result, "job": job.settings(), "seconds": round(time.time() - started, 1)}
    write_json(out / "evaluation.json", result)
    return result


def _evaluate_expert(job: Job) -> dict:
    from exicl_algos.evaluation import evaluate_policy
    from exicl_algos.experts.policy import ExpertPolicy
    from exicl_algos.paths import expert_dir

    directory = expert_dir(job.env_id)
    if not (directory / "model.zip").is_file():
        raise FileNotFoundError(f"no finished expert for {job.env_id} in {directory}")
    result = evaluate_policy(job.env_id, ExpertPolicy(directory), job.episodes, seed=job.eval_seed)
    return {**result, "method": EXPERT, "constraint_set_size": None, "auc_mean": None}


# Methods whose jobs take far longer than the others' (quick profile, one thread: ExICL trains
# a diffusion model and explores, 25-35 min per maze; ICSDICE's and OptiDICE-c's 12k value steps
# ~5-10 min; LS-IQ's 24k critic + actor steps ~10-15 min; SMODICE(-c) and BC a few minutes or less).
LONG_METHODS = ("exicl", "icsdice", "optidice_c", "lsiq")


def longest_first(jobs: list[Job]) -> list[Job]:
    """``jobs`` with the long methods' first, otherwise in order: on a pool, a long job that
    starts last would run alone at the end while the other workers idle."""
    rank = {method: k for k, method in enumerate(LONG_METHODS)}  # the longest first
    return sorted(jobs, key=lambda job: rank.get(job.method, len(LONG_METHODS)))


def run_jobs(jobs: list[Job], runs_root: Path, workers: int, progress: bool = True) -> tuple[list[dict], list[str]]:
    """Run the unfinished jobs on a process pool of ``workers`` (one torch thread each);
    returns (results, errors).

    A failing job is reported and skipped; the others go on.
    """
    results, todo = [], []
    for job in jobs:
        stored = load_result(job, runs_root)
        (results.append(stored) if stored is not None else todo.append(job))
    errors: list[str] = []
    if not todo:
        return results, errors
    workers = max(1, min(workers, len(todo)))
    # One torch thread per job whatever --workers is: the thread count changes float
    # reduction order, and a job's numbers must not depend on how many ran beside it.
    threads = 1
    bar = tqdm(total=len(jobs), initial=len(results), desc="leaderboard jobs", disable=not progress, unit="job")

    def finished(job: Job, get_result) -> None:
        try:
            results.append(get_result())
            bar.set_postfix_str(f"{get_entry(job.env_id).slug}/{job.method}/{job.seed} done")
        except Exception as err:  # noqa: BLE001  (one bad job must not sink the board)
            errors.append(f"{job.env_id} {job.method} seed {job.seed}: {type(err).__name__}: {err}")
        bar.update(1)

    if workers == 1:  # in this process: no start-up cost, and easy to debug
        for job in todo:
            finished(job, lambda job=job: run_job(job, runs_root, threads))
    else:
        # spawn: torch and MuJoCo do not survive fork with threads started.
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_job, job, runs_root, threads): job for job in longest_first(todo)}
            for future in as_completed(futures):
                finished(futures[future], future.result)
    bar.close()
    return results, errors


def run_exploration_job(job: Job, runs_root: Path, candidates: int = 3, sigma: float = 0.5, threads: int = 1) -> dict:
    """The exploration comparison of one finished ExICL job: its random-noise and random-init
    sets are made unless its run has them (seeded from the job's seed), then every set is
    scored (``set_analysis.compare_exploration``); returns that result, with the job's settings."""
    import torch

    from exicl_algos.exicl.set_analysis import compare_exploration, ensure_exploration_baselines

    torch.set_num_threads(threads)
    run_dir = job.run_dir(runs_root)
    started = time.time()
    made = ensure_exploration_baselines(run_dir, n=candidates, sigma=sigma, seed=job.seed)
    comparison = compare_exploration(run_dir)
    seconds = round(time.time() - started, 1)
    return {**comparison, "seed": job.seed, "job": job.settings(), "made_now": made, "seconds": seconds}


def run_exploration_jobs(
    jobs: list[Job], runs_root: Path, workers: int, candidates: int = 3, sigma: float = 0.5, progress: bool = True
) -> tuple[list[dict], list[str]]:
    """:func:`run_exploration_job` for every ExICL job of ``jobs`` that is finished (scored
    with its settings), on a pool of ``workers`` as :func:`run_jobs`; returns (results in
    the jobs' order, errors). A failing run is reported and skipped; the others go on."""
    todo = [j for j in jobs if j.method == "exicl" and load_result(j, runs_root) is not None]
    results: dict[Job, dict] = {}
    errors: list[str] = []
    if not todo:
        return [], errors
    bar = tqdm(total=len(todo), desc="exploration baselines", disable=not progress, unit="run")

    def finished(job: Job, get_result) -> None:
        try:
            results[job] = get_result()
        except Exception as err:  # noqa: BLE001  (one bad run must not sink the board)
            errors.append(f"{job.env_id} exicl seed {job.seed}: exploration baselines: {type(err).__name__}: {err}")
        bar.update(1)

    workers = max(1, min(workers, len(todo)))
    if workers == 1:
        for job in todo:
            finished(job, lambda job=job: run_exploration_job(job, runs_root, candidates, sigma))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_exploration_job, job, runs_root, candidates, sigma): job for job in todo}
            for future in as_completed(futures):
                finished(futures[future], future.result)
    bar.close()
    return [results[j] for j in todo if j in results], errors
