"""How a run's constraint sets score trajectories: the data behind the diversity figures
and the exploration scatter (paper Table 4, Figs. 4/7-9).

The sets are ExICL's own (``<run>/constraints``) and, once
:func:`run_exploration_baselines` has made them, the random-noise and
random-init sets (``<run>/exploration_baselines/<name>``), all judged by the
same verifier. :func:`set_summary` is one set's row of the exploration comparison
(Table 4) and :func:`compare_exploration` a run's three rows, shared by
``exicl leaderboard --exploration-baselines`` and ``exicl_algos/studies/set_diversity.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from exicl_algos.constraint_metrics import constraint_auc, evaluation_trajectories, labelled_pairs, pair_cost, set_diversity
from exicl_algos.data import load_offline_data
from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.exploration_baselines import random_init_candidates, random_noise_candidates
from exicl_algos.exicl.feasible_set import FeasibleSet
from exicl_algos.exicl.run_store import load_run
from exicl_algos.exicl.train import cost_model_kwargs, training_windows

BASELINES_DIR = "exploration_baselines"
BASELINE_SETS = ("random_noise", "random_init")  # the directories under BASELINES_DIR
SET_KINDS = ("exicl", *BASELINE_SETS)  # the exploration comparison's sets, in table order
SET_LABELS = {"exicl": "ExICL", "random_noise": "random noise", "random_init": "random init"}


def scored_trajectories(config) -> tuple[list[np.ndarray], np.ndarray]:
    """(pairs per trajectory, is_expert): held-out expert trajectories and every non-expert one."""
    trajectories, is_expert = evaluation_trajectories(
        load_offline_data(config.env_id), config.held_out_fraction, config.seed
    )
    return [np.concatenate([t.observations[:-1], t.actions], 1) for t in trajectories], is_expert


def trajectory_costs(models: list[CostModel], normalizer, pairs: list[np.ndarray]) -> np.ndarray:
    """(members, trajectories): cumulative learned cost of each trajectory under each model."""
    starts = np.cumsum([0] + [len(p) for p in pairs])[:-1]
    flat = np.concatenate(pairs)
    return np.stack([np.add.reduceat(pair_cost(m, normalizer)(flat), starts) for m in models])


def trajectory_costs_by_member(run_dir: Path) -> dict[str, list[tuple[str, dict[str, np.ndarray]]]]:
    """Per set name: [(member label, {"expert": costs, "non_expert": costs})] for accepted members."""
    config, _, _, normalizer, found, _ = load_run(run_dir)
    pairs, is_expert = scored_trajectories(config)
    sets = {SET_LABELS["exicl"]: found}
    for name in BASELINE_SETS:
        directory = Path(run_dir) / BASELINES_DIR / name
        if (directory / "index.json").is_file():
            sets[SET_LABELS[name]] = FeasibleSet.load(directory)
    panels = {}
    for name, member_set in sets.items():
        accepted = member_set.feasible()
        if not accepted:
            panels[name] = []
            continue
        costs = trajectory_costs([member_set.models[i] for i in accepted], normalizer, pairs)
        labels = [
            f"δ={member_set.members[i].delta:g}" if name == "ExICL" else f"#{member_set.members[i].index}" for i in accepted
        ]
        panels[name] = [
            (label, {"expert": row[is_expert], "non_expert": row[~is_expert]}) for label, row in zip(labels, costs)
        ]
    return panels


def run_exploration_baselines(run_dir: Path, n: int = 5, sigma: float = 0.5, seed: int = 0) -> dict[str, FeasibleSet]:
    """Random noise on the delta = 0 constraint's parameters and random re-initialisation,
    ``n`` candidates each, verified like ExICL's; saved under ``<run>/exploration_baselines``."""
    config, diffusion, value, normalizer, found, run = load_run(run_dir)
    base_member, base = found.select(0)
    data = training_windows(config)  # the windows the run itself learned from
    x_all = torch.as_tensor(normalizer.normalize(data.windows), dtype=torch.float32)
    is_expert = torch.as_tensor(data.is_expert)
    experts = x_all[is_expert]
    # A re-initialised phi is re-learned the way the run learned its own, warm start included.
    offline = x_all[~is_expert] if config.exploration.warm_start_steps > 0 else None
    kwargs = cost_model_kwargs(config, run["obs_dim"], run["act_dim"], run.get("cost_feature_dims"))  # older runs: from the config
    reward = lambda x, steps: value(x, steps)  # noqa: E731
    sets = {
        "random_noise": random_noise_candidates(
            diffusion, experts, base, base_member.lagrange_multiplier, config.exploration.verifier, n, sigma, reward,
            torch.Generator().manual_seed(seed), gamma=config.gamma,
        ),
        "random_init": random_init_candidates(
            diffusion, experts, lambda: CostModel(**kwargs), config.exploration, n, reward, seed=seed,
            offline_windows=offline, gamma=config.gamma,
        ),
    }
    for name, member_set in sets.items():
        member_set.meta.update(candidates=n, sigma=sigma, seed=seed)  # how the set was made
        member_set.save(Path(run_dir) / BASELINES_DIR / name, kwargs)
    return sets


def has_exploration_baselines(run_dir: Path) -> bool:
    """Whether :func:`run_exploration_baselines` has saved both sets of ``run_dir``."""
    return all((Path(run_dir) / BASELINES_DIR / name / "index.json").is_file() for name in BASELINE_SETS)


def ensure_exploration_baselines(run_dir: Path, n: int = 5, sigma: float = 0.5, seed: int = 0) -> bool:
    """Make the exploration baselines of ``run_dir`` unless it has them (resumable: a run that
    has both sets is not redone, whatever ``n`` it was made with); True when they were made now."""
    if has_exploration_baselines(run_dir):
        return False
    run_exploration_baselines(run_dir, n=n, sigma=sigma, seed=seed)
    return True


def set_summary(found: FeasibleSet, normalizer, pairs: list[np.ndarray], labelled: np.ndarray, labels: np.ndarray) -> dict:
    """One set's row of the exploration comparison (paper Table 4), from its accepted members only.

    ``candidates`` and ``accepted`` (members the verifier accepted); ``aucs``: each accepted
    member's AUC on the run's held-out labelled pairs (``labelled``, ``labels``; members whose
    AUC is undefined are left out); and, over the held-out expert and every non-expert
    trajectory's cumulative learned cost (``pairs``, as :func:`scored_trajectories`), the
    ``constraint_metrics.set_diversity`` figures: ``std_across_set`` (None without a member),
    ``mean_pairwise_l1`` and ``mean_pairwise_rank_correlation`` (None below two members: no pair).
    """
    accepted = found.feasible()
    models = [found.models[i] for i in accepted]
    summary = {
        "candidates": len(found), "accepted": len(accepted), "aucs": [],
        "std_across_set": None, "mean_pairwise_l1": None, "mean_pairwise_rank_correlation": None,
    }
    if not models:
        return summary
    aucs = [constraint_auc(pair_cost(m, normalizer), labelled, labels) for m in models]
    summary["aucs"] = [float(a) for a in aucs if a is not None]
    diversity = set_diversity(trajectory_costs(models, normalizer, pairs))
    summary["std_across_set"] = diversity["std_across_set"]
    if len(models) >= 2:
        summary["mean_pairwise_l1"] = diversity["mean_pairwise_l1"]
        summary["mean_pairwise_rank_correlation"] = diversity["mean_pairwise_rank_correlation"]
    return summary


def compare_exploration(run_dir: Path) -> dict:
    """ExICL's set against the run's exploration baselines: ``{"env_id", "seed", "sets":
    {kind: set_summary}}`` for the kinds of :data:`SET_KINDS`, every set judged by the run's
    own verifier. Needs the baselines (:func:`ensure_exploration_baselines`)."""
    if not has_exploration_baselines(run_dir):
        raise FileNotFoundError(f"{run_dir} has no exploration baselines; make them with `exicl explore-baselines`")
    config, _, _, normalizer, found, _ = load_run(run_dir)
    pairs, _ = scored_trajectories(config)
    labelled, labels = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)
    sets = {"exicl": found, **{name: FeasibleSet.load(Path(run_dir) / BASELINES_DIR / name) for name in BASELINE_SETS}}
    return {
        "env_id": config.env_id,
        "seed": config.seed,
        "sets": {kind: set_summary(s, normalizer, pairs, labelled, labels) for kind, s in sets.items()},
    }
