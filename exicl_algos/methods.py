"""The methods the benchmark knows: how to train each one and how to score a run of it.

Every method writes a run directory with a ``run.json`` that names it
(``{"method": "bc", "env_id": ..., "seed": ..., ...}``), so ``exicl evaluate --run``
and the leaderboard need no flag to know what they are looking at. Every
``evaluate`` returns the same JSON keys (see :data:`RESULT_KEYS`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

# Keys every method's evaluation returns (None where a method has no constraint).
RESULT_KEYS = (
    "env_id",
    "method",
    "episodes",
    "reward_mean",
    "reward_std",
    "cost_mean",
    "cost_std",
    "feasible_reward_mean",
    "feasible_reward_std",
    "violation_rate",
    "success_rate",
    "constraint_set_size",
    "auc_mean",
)


class RunConfigError(ValueError):
    """The run directory holds a run trained with a different config."""


@dataclass(frozen=True)
class Method:
    """One learner: where its train and evaluate functions live (imported lazily)."""

    name: str  # the --algo name
    description: str  # one line for --help and tables
    train: str  # "module:function", called as f(env_id, profile, seed, out, progress, expert_episodes=None) -> None
    evaluate: str  # "module:function", called as f(run_dir, episodes, seed, progress) -> dict
    learns_constraint: bool  # whether runs have a learned cost to score (AUC, maps)
    cost: str | None = None  # "module:function", f(run_dir) -> raw (s, a) pairs -> P(infeasible) in [0, 1]

    def train_fn(self) -> Callable:
        return _resolve(self.train)

    def evaluate_fn(self) -> Callable:
        return _resolve(self.evaluate)

    def config_fn(self) -> Callable:
        """f(env_id, profile, seed, expert_episodes) -> the ``config.json`` such a run records
        (``run_config`` beside the train function)."""
        return _resolve(self.train.split(":")[0] + ":run_config")

    def complete_fn(self) -> Callable:
        """f(recorded config.json) -> it with settings added since it was written read as what the run did
        (``complete_record`` beside the train function; unchanged for a method that has none)."""
        module = importlib.import_module(self.train.split(":")[0])
        return getattr(module, "complete_record", lambda recorded: recorded)

    def cost_fn(self) -> Callable:
        if self.cost is None:
            raise ValueError(f"{self.name} learns no constraint")
        return _resolve(self.cost)


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("exicl", "ExICL (diffusion verifier, exploration)", "exicl_algos.exicl.train:train_method",
               "exicl_algos.exicl.evaluate:evaluate_run", True, "exicl_algos.exicl.evaluate:learned_cost"),
        Method("bc", "behaviour cloning on expert data", "baselines.bc:train_method", "baselines.bc:evaluate_run", False),
        Method("icsdice", "ICSDICE (Quan et al. 2024)", "baselines.icsdice:train_method",
               "baselines.icsdice:evaluate_run", True, "baselines.icsdice:learned_cost"),
        Method("optidice_c", "OptiDICE-c (ICSDICE with OptiDICE's objective)", "baselines.optidice_c:train_method",
               "baselines.optidice_c:evaluate_run", True, "baselines.optidice_c:learned_cost"),
        Method("smodice", "SMODICE (Ma et al. 2022), no cost", "baselines.smodice:train_method",
               "baselines.smodice:evaluate_run", False),
        Method("smodice_c", "SMODICE-c (SMODICE + env reward), no cost", "baselines.smodice_c:train_method",
               "baselines.smodice_c:evaluate_run", False),
        Method("lsiq", "LS-IQ (Al-Hafez et al. 2023), offline, no cost", "baselines.lsiq:train_method",
               "baselines.lsiq:evaluate_run", False),
    )
}


def get_method(name: str) -> Method:
    """The method called ``name``, or a ValueError listing the known ones."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(METHODS)}") from None


def read_run(run_dir: Path) -> dict:
    """The ``run.json`` of a finished run (FileNotFoundError naming the fix otherwise)."""
    path = Path(run_dir) / "run.json"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a finished run (no run.json); train it with `exicl train`")
    from exicl_algos.checkpoints import read_json  # lazily: this module stays free of torch

    run = read_json(path)
    run.setdefault("method", "exicl")  # runs written before methods were named
    return run


def evaluate_run_dir(
    run_dir: Path, episodes: int, seed: int, progress: bool = False, member: str | int | None = None
) -> dict:
    """Score any finished run with its own method's evaluation.

    ``member``: ExICL only, the feasible-set member its planner follows (an index or a
    ``FeasibleSet.select`` rule; None: the paper's ``"largest_delta"``).
    """
    method = get_method(read_run(run_dir)["method"])
    if member is None:
        result = method.evaluate_fn()(Path(run_dir), episodes, seed, progress)
    elif method.name == "exicl":
        result = method.evaluate_fn()(Path(run_dir), episodes, seed, progress, select=member)
    else:
        raise ValueError(f"{run_dir} is a {method.name} run: choosing a constraint member applies to ExICL runs only")
    missing = [k for k in RESULT_KEYS if k not in result]
    if missing:
        raise RuntimeError(f"{method.name} evaluation is missing keys {missing}")
    return result


def _resolve(target: str) -> Callable:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
