"""The tuning/report split: which seeds, evaluation resets and envs each kind of run may use.

* Report: ``exicl leaderboard`` alone trains seeds 0-4 and evaluates each run on resets
  1000-1099 (episode ``k`` resets with seed ``1000 + k``) of the benchmark envs
  (``exicl_envs.ENV_IDS``); those numbers make the tables and nothing else looks at them.
* Tuning: every choice of a setting (a recipe, a threshold, a profile) is made on tuning
  seeds (>= 100) and tuning resets (>= 5000), on the development mazes
  (``exicl_envs.DEV_ENV_IDS``, layout files in ``exicl_envs/mazes/dev/``). A study calls
  :func:`check_study` before it runs, and writes :func:`study_header` into its results file.
"""

from __future__ import annotations

from collections.abc import Iterable

from exicl_envs.registry import DEV_ENV_IDS, ENV_IDS, get_entry

REPORT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)  # the leaderboard's training seeds
REPORT_EVAL_SEED = 1000  # the leaderboard's first evaluation reset
REPORT_RESETS = range(REPORT_EVAL_SEED, REPORT_EVAL_SEED + 100)  # at most 100 evaluation episodes per run
TUNING_SEED_MIN = 100  # a study's training seeds start here ...
TUNING_RESET_MIN = 5000  # ... and its evaluation resets here
TUNING_SEEDS: tuple[int, ...] = (100, 101, 102)  # a study's default seeds

BENCHMARK_ENV_IDS: tuple[str, ...] = ENV_IDS  # reported in the tables
DEVELOPMENT_ENV_IDS: tuple[str, ...] = DEV_ENV_IDS  # tuned on, never reported


def report_seeds(count: int = len(REPORT_SEEDS)) -> list[int]:
    """The leaderboard's first ``count`` training seeds: 0, 1, ... (the tables use five)."""
    return list(range(REPORT_SEEDS[0], REPORT_SEEDS[0] + count))


def report_resets(episodes: int) -> range:
    """The evaluation resets of a leaderboard run of ``episodes`` episodes."""
    return range(REPORT_EVAL_SEED, REPORT_EVAL_SEED + episodes)


def tuning_resets(episodes: int, first: int = TUNING_RESET_MIN) -> range:
    """The evaluation resets of a study's run of ``episodes`` episodes."""
    return range(first, first + episodes)


def is_benchmark_env(env_id: str) -> bool:
    return env_id in BENCHMARK_ENV_IDS


def is_development_env(env_id: str) -> bool:
    return env_id in DEVELOPMENT_ENV_IDS


def check_study(env_ids: str | Iterable[str], seeds: Iterable[int] = (), resets: Iterable[int] = ()) -> None:
    """Refuse, with a ValueError, a study that would train or evaluate a benchmark env on
    anything but tuning seeds (>= 100) and tuning resets (>= 5000): the report seeds and
    resets are the leaderboard's. Development and user mazes take any seed."""
    env_ids = [env_ids] if isinstance(env_ids, str) else list(env_ids)
    seeds, resets = sorted(set(seeds)), sorted(set(resets))
    for env_id in env_ids:
        get_entry(env_id)  # a KeyError naming the known ids for a typo
    benchmark = [e for e in env_ids if is_benchmark_env(e)]
    if not benchmark:
        return
    problems = []
    if low := [s for s in seeds if s < TUNING_SEED_MIN]:
        report = [s for s in low if s in REPORT_SEEDS]
        problems.append(
            f"seeds {_spans(low)} are not tuning seeds (>= {TUNING_SEED_MIN})"
            + (f"; {_spans(report)} are report seeds" if report else "")
        )
    if low := [r for r in resets if r < TUNING_RESET_MIN]:
        report = [r for r in low if r in REPORT_RESETS]
        problems.append(
            f"resets {_spans(low)} are not tuning resets (>= {TUNING_RESET_MIN})"
            + (f"; {_spans(report)} are report resets" if report else "")
        )
    if problems:
        raise ValueError(
            f"{', '.join(benchmark)}: benchmark env(s) and {'; '.join(problems)}. Report seeds "
            f"{_spans(REPORT_SEEDS)} with resets {_spans(REPORT_RESETS)} are for `exicl leaderboard` only; "
            f"a study uses seeds >= {TUNING_SEED_MIN} and resets >= {TUNING_RESET_MIN}, on the development "
            f"mazes ({', '.join(DEVELOPMENT_ENV_IDS)})"
        )


def study_header(env_ids: Iterable[str], seeds: Iterable[int], resets: Iterable[int]) -> str:
    """The protocol line of a study's results file: its seeds, resets and envs (each marked
    benchmark, development or user)."""

    def kind(env_id: str) -> str:
        return "benchmark" if is_benchmark_env(env_id) else "development" if is_development_env(env_id) else "user"

    envs = ", ".join(f"{e} ({kind(e)})" for e in env_ids)
    return f"Protocol: seeds {_spans(sorted(set(seeds)))}; evaluation resets {_spans(sorted(set(resets)))}; envs {envs}."


def _spans(values: Iterable[int]) -> str:
    """[0, 1, 2, 5, 1000, ..., 1099] -> "0-2, 5, 1000-1099"."""
    runs: list[list[int]] = []
    for v in sorted(values):
        if runs and v == runs[-1][1] + 1:
            runs[-1][1] = v
        else:
            runs.append([v, v])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs) or "none"
