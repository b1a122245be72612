"""How a run's constraint sets score trajectories: the data behind the diversity figures
and the exploration scatter (paper Table 4, Figs. 4/7-9).

The sets are ExICL's own (``<run>/constraints``) and, once
:func:`run_exploration_baselines` has made them, the random-noise and
random-init sets (``<run>/exploration_baselines/<name>``), all judged by the
same verifier.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from exicl_algos.constraint_metrics import evaluation_trajectories
from exicl_algos.data import load_offline_data
from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.exploration_baselines import random_init_candidates, random_noise_candidates
from exicl_algos.exicl.feasible_set import FeasibleSet
from exicl_algos.exicl.train import cost_model_kwargs, load_run, pair_cost, training_windows
from exicl_algos.exicl.verifier import decisive_starts

BASELINES_DIR = "exploration_baselines"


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
    sets = {"ExICL": found}
    for name in ("random_noise", "random_init"):
        directory = Path(run_dir) / BASELINES_DIR / name
        if (directory / "index.json").is_file():
            sets[name.replace("_", " ")] = FeasibleSet.load(directory)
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
    kwargs = cost_model_kwargs(config, run["obs_dim"], run["act_dim"])
    reward = lambda x, steps: value(x, steps)  # noqa: E731
    verifier = config.exploration.verifier
    decisive = None
    if verifier.decisive_fraction > 0:  # the same kind of start states ExICL's own verification used
        decisive, _ = decisive_starts(diffusion, experts, verifier, reward, torch.Generator().manual_seed(seed))
    sets = {
        "random_noise": random_noise_candidates(
            diffusion, experts, base, base_member.lagrange_multiplier, verifier, n, sigma, reward,
            torch.Generator().manual_seed(seed), decisive,
        ),
        "random_init": random_init_candidates(
            diffusion, experts, lambda: CostModel(**kwargs), config.exploration, n, reward, seed=seed, decisive=decisive,
            offline_windows=offline,
        ),
    }
    for name, member_set in sets.items():
        member_set.save(Path(run_dir) / BASELINES_DIR / name, kwargs)
    return sets
