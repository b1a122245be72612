"""Evaluate a finished ExICL run: the guided planner in the env, and the constraint set."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exicl_algos.evaluation import evaluate_batched_policy
from exicl_algos.exicl.planner import DiffusionPlanner
from exicl_algos.exicl.train import load_run


def evaluate_run(run_dir: Path, episodes: int, seed: int, select: str | int = "largest_delta", progress: bool = False) -> dict:
    """Metrics of the planner guided by the selected constraint, plus the set's figures."""
    config, diffusion, value, normalizer, found, run = load_run(run_dir)
    member, model = found.select(select)
    planner = DiffusionPlanner(
        diffusion,
        normalizer,
        config.exploration.verifier,
        cost=model,
        lagrange_multiplier=member.lagrange_multiplier,
        reward=lambda x, steps: value(x, steps),
        replan_every=config.replan_every,
        seed=seed,
    )
    result = evaluate_batched_policy(config.env_id, planner, episodes, seed=seed, progress=progress)
    aucs = [m.auc for m in found.members if m.accepted and m.auc is not None]
    result.update(
        method="exicl",
        run=str(run_dir),
        constraint_set_size=len(found.feasible()),
        selected_member=member.index,
        auc_selected=member.auc,
        auc_mean=float(np.mean(aucs)) if aucs else None,
    )
    return result
