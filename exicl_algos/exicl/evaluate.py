"""Evaluate a finished ExICL run: the guided planner in the env, and the constraint set."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exicl_algos.constraint_metrics import PairCost, constraint_map_iou, labelled_pairs, set_diversity
from exicl_algos.evaluation import evaluate_batched_policy
from exicl_algos.exicl.planner import DiffusionPlanner, planner_costs
from exicl_algos.exicl.set_analysis import scored_trajectories, trajectory_costs
from exicl_algos.exicl.train import load_inverse_dynamics, load_run, pair_cost
from exicl_envs.registry import get_entry


def run_planner(run_dir: Path, seed: int, select: str | int = "largest_delta") -> DiffusionPlanner:
    """The run's planner, guided by the selected member of its constraint set (as ``exicl evaluate`` plays it)."""
    return _planner(run_dir, load_run(run_dir), seed, select)


def _planner(run_dir: Path, loaded: tuple, seed: int, select: str | int) -> DiffusionPlanner:
    """:func:`run_planner` on what :func:`load_run` returned for ``run_dir``."""
    config, diffusion, value, normalizer, found, run = loaded
    if not found.feasible():
        raise ValueError(
            f"{run_dir}: the exploration accepted none of its {len(found.members)} candidate constraints "
            "(their verdicts are in run.json), so there is no ExICL planner to evaluate"
        )
    member, model = found.select(select)
    guide_cost, selection_cost = planner_costs(model, config.planner_cost_margin, config.planner_margin_guides)
    return DiffusionPlanner(
        diffusion,
        normalizer,
        config.planner_verifier(),
        cost=guide_cost,
        selection_cost=selection_cost,
        lagrange_multiplier=config.planner_lambda(member.lagrange_multiplier),
        reward=lambda x, steps: value(x, steps),
        replan_every=config.replan_every,
        seed=seed,
        candidates=config.planner_candidates,
        selection=config.planner_selection,
        inverse_dynamics=load_inverse_dynamics(run_dir, run["obs_dim"], run["act_dim"]),
    )


def evaluate_run(run_dir: Path, episodes: int, seed: int, progress: bool = False, select: str | int = "largest_delta") -> dict:
    """Metrics of the planner guided by the selected constraint, plus the set's figures."""
    loaded = load_run(run_dir)
    planner = _planner(run_dir, loaded, seed, select)  # first: it explains a set with nothing accepted
    config, _, _, normalizer, found, run = loaded
    member, _ = found.select(select)
    result = evaluate_batched_policy(config.env_id, planner, episodes, seed=seed, progress=progress)
    accepted = found.feasible()
    models = [found.models[i] for i in accepted]
    aucs = [found.members[i].auc for i in accepted if found.members[i].auc is not None]
    pairs, _ = scored_trajectories(config)
    result.update(
        method="exicl",
        run=str(run_dir),
        constraint_set_size=len(accepted),
        selected_member=member.index,
        auc_selected=member.auc,
        auc_mean=float(np.mean(aucs)) if aucs else None,
        diversity=set_diversity(trajectory_costs(models, normalizer, pairs)),
        pairs_consumed=run.get("pairs_consumed_to_first_feasible"),
        # Mean wall-clock of one verification over the exploration (None for runs made before it was recorded).
        verification_s_mean=_mean_or_none([m.extra.get("verification_s") for m in found.members]),
        iou_mean=None,
    )
    if get_entry(config.env_id).suite == "pointmaze":
        labelled, _ = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)
        ious = [constraint_map_iou(pair_cost(m, normalizer, infeasibility=True), config.env_id, labelled) for m in models]
        result.update(iou_mean=float(np.mean(ious)), iou_per_member=[round(v, 4) for v in ious])
    return result


def _mean_or_none(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


def learned_cost(run_dir: Path) -> PairCost:
    """The selected (largest-delta) constraint as P(infeasible) = 1 - phi of raw (s, a) pairs."""
    _, _, _, normalizer, found, _ = load_run(run_dir)
    _, model = found.select("largest_delta")
    return pair_cost(model, normalizer, infeasibility=True)
