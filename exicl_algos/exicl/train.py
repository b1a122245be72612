"""One ExICL run, end to end and resumable: data -> trajectory, value and inverse dynamics
models -> exploration -> feasible set. What the run directory holds and how it is loaded:
:mod:`exicl_algos.exicl.run_store`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm

from exicl_algos.atomic import write_json
from exicl_algos.checkpoints import load_checkpoint, read_json, save_checkpoint
from exicl_algos.constraint_metrics import constraint_auc, held_out_split, labelled_pairs, pair_cost, training_experts
from exicl_algos.data import load_offline_data
from exicl_algos.exicl.config import RUN_FORMAT, ExICLConfig
from exicl_algos.exicl.config import complete_record  # noqa: F401  (Method.complete_fn finds it beside run_config)
from exicl_algos.exicl.cost_inputs import separating_dims
from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.diffusion import GaussianDiffusion, Normalizer, build_diffusion, denoising_errors, make_windows
from exicl_algos.exicl.exploration import explore
from exicl_algos.exicl.feasible_set import FeasibleSet, Member
from exicl_algos.exicl.inverse_dynamics import InverseDynamics, inverse_dynamics_loss
from exicl_algos.exicl.run_store import (
    CONFIG_FILE,
    CONSTRAINTS_DIR,
    DIFFUSION_CHECKS_FILE,
    DIFFUSION_FILE,
    FINISHED_RUN_FILES,
    INVERSE_DYNAMICS_FILE,
    NORMALIZER_FILE,
    RUN_FILE,
    VALUE_FILE,
    read_config,
)
from exicl_algos.exicl.value_model import ValueModel, value_loss, window_returns
from exicl_algos.exicl.verifier import calibrated_match_tolerance, calibrated_opening_tolerance
from exicl_algos.methods import RunConfigError


def _train_model(
    name: str,
    model: torch.nn.Module,
    loss_fn,
    steps: int,
    config: ExICLConfig,
    path: Path,
    progress: bool,
    ema_decay: float | None = None,
) -> float:
    """Adam on ``loss_fn(batch_generator)`` for ``steps`` steps, checkpointed to ``path`` (resumable).

    With ``ema_decay``, an exponential moving average of the weights is kept
    beside them (checkpoint key ``"ema"``) and loaded into ``model`` at the end.
    Returns the wall-clock seconds spent training this model, summed over every
    process that worked on it.
    """
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, foreach=True)  # one kernel per op, not per tensor: faster on CPU
    averaged = None if ema_decay is None else AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(ema_decay))
    generator = torch.Generator().manual_seed(config.seed)  # batches and noise
    done, seconds_before = 0, 0.0
    if path.is_file():
        state = load_checkpoint(path)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        if averaged is not None:
            if "ema" not in state:
                raise ValueError(f"{path} was trained without a weight average; retrain it or set the EMA decay to None")
            averaged.module.load_state_dict(state["ema"])
            averaged.n_averaged.fill_(state["ema_updates"])
        done, seconds_before = state["step"], state["wall_clock_s"]
        generator.set_state(state["generator"])  # so a resumed run draws what an uninterrupted one would
    started = time.time()

    def seconds() -> float:
        return round(seconds_before + time.time() - started, 1)

    # What the checkpoint records, returned as is: a rerun then reports exactly what the first run did.
    recorded = seconds_before if path.is_file() else seconds()
    bar = tqdm(total=steps, initial=done, desc=f"train {name}", disable=not progress, unit="step")
    while done < steps:
        loss = loss_fn(generator)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if averaged is not None:
            averaged.update_parameters(model)
        done += 1
        bar.update(1)
        if done % 50 == 0:
            bar.set_postfix(loss=f"{loss.item():.4f}")
        if done % config.checkpoint_every == 0 or done == steps:
            state = {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "step": done,
                "wall_clock_s": seconds(),
                "generator": generator.get_state(),
            }
            recorded = state["wall_clock_s"]
            if averaged is not None:
                state["ema"] = averaged.module.state_dict()
                state["ema_updates"] = int(averaged.n_averaged)
            save_checkpoint(state, path)
    bar.close()
    if averaged is not None:
        model.load_state_dict(averaged.module.state_dict())
    return recorded


# Held-out expert windows the trajectory model's denoising error is measured on (at most).
CHECK_WINDOWS = 512


def train_diffusion(
    config: ExICLConfig,
    diffusion: GaussianDiffusion,
    loss_fn,
    held_out: torch.Tensor,
    normalizer: Normalizer,
    out: Path,
    progress: bool,
) -> tuple[float, list[dict]]:
    """Train the trajectory model ``diffusion_steps`` steps, and with ``diffusion_target_error``
    on in stretches of ``diffusion_check_every`` until the mean denoising error of the held-out
    expert windows ``held_out`` (normalised, ``(M, H, D)``) is within the target, or
    ``diffusion_max_steps``. Resumable: the checks are kept in ``diffusion_checks.json``.
    Returns the training seconds and the checks (``[{"step", "error"}]``; none without a target).
    """
    path, checks_path = out / DIFFUSION_FILE, out / DIFFUSION_CHECKS_FILE
    train = lambda steps: _train_model(  # noqa: E731
        "diffusion", diffusion, loss_fn, steps, config, path, progress, ema_decay=config.diffusion_ema_decay
    )
    if config.diffusion_target_error is None:
        return train(config.diffusion_steps), []
    dims = config.diffusion_error_dims or tuple(range(diffusion.observation_dim))
    scale = torch.as_tensor(normalizer.std[list(dims)], dtype=torch.float32)
    pick = np.random.default_rng(config.seed).permutation(len(held_out))[:CHECK_WINDOWS]
    checks = read_json(checks_path) if checks_path.is_file() else []
    steps = config.diffusion_steps if not checks else checks[-1]["step"]
    while True:
        seconds = train(steps)
        if not checks or checks[-1]["step"] != steps:
            generator = torch.Generator().manual_seed(config.seed)  # the same noise at every check
            diffusion.eval()
            errors = denoising_errors(diffusion, held_out[torch.as_tensor(pick)], scale, dims, generator)
            diffusion.train()
            checks.append({"step": steps, "error": round(float(torch.stack(list(errors.values())).mean()), 5)})
            write_json(checks_path, checks)
            if progress:
                tqdm.write(f"diffusion step {steps}: held-out denoising error {checks[-1]['error']:.4f}")
        if checks[-1]["error"] <= config.diffusion_target_error or steps >= config.diffusion_max_steps:
            return seconds, checks
        steps = min(steps + config.diffusion_check_every, config.diffusion_max_steps)


def cost_model_kwargs(config: ExICLConfig, obs_dim: int, act_dim: int, chosen_dims: list[int] | None = None) -> dict:
    """The CostModel arguments of a run; ``chosen_dims``: the inputs ``cost_separating_auc`` chose
    (recorded in run.json as ``cost_feature_dims``)."""
    dims = list(range(obs_dim)) if config.cost_state_only else None
    if config.cost_feature_dims is not None:
        dims = list(config.cost_feature_dims)
    if chosen_dims is not None:
        dims = list(chosen_dims)
    return {
        "transition_dim": obs_dim + act_dim,
        "feature_dims": dims,
        "hidden": list(config.cost_hidden),
        "fourier_octaves": config.cost_fourier_octaves,
    }


@dataclass(frozen=True)
class TrainingWindows:
    """The raw windows every ExICL model trains on (held-out experts excluded)."""

    windows: np.ndarray  # (N, H, obs_dim + act_dim) raw transitions
    starts: np.ndarray  # (N, 2): (trajectory, t) of each window's first step
    returns: np.ndarray  # (N,) discounted return-to-go at each window's start
    is_expert: np.ndarray  # (N,) bool: the window comes from a training expert trajectory
    held_out_windows: np.ndarray  # (M, H, obs_dim + act_dim) raw windows of the held-out experts (no costs)
    state_action_pairs: int  # (s, a) pairs in the training trajectories
    obs_dim: int
    act_dim: int


def batch_indices(
    n_windows: int, opening: torch.Tensor, opening_share: float, batch_size: int, generator: torch.Generator
) -> torch.Tensor:
    """Indices of one training batch of the trajectory model, (batch_size,): uniform over the
    ``n_windows``, except that the first ``round(opening_share * batch_size)`` are drawn from
    ``opening``, the windows that start in an episode's first horizon steps. The planner starts
    every episode there, and a uniform draw holds about horizon / episode length of them."""
    idx = torch.randint(0, n_windows, (batch_size,), generator=generator)
    n_opening = round(opening_share * batch_size)
    if n_opening:
        if not len(opening):
            raise ValueError("episode_start_share > 0 needs windows from the first steps of an episode; there are none")
        idx[:n_opening] = opening[torch.randint(0, len(opening), (n_opening,), generator=generator)]
    return idx


def training_windows(config: ExICLConfig) -> TrainingWindows:
    """Windows of the training trajectories: experts (minus the held-out split), then the rest."""
    data = load_offline_data(config.env_id)  # no costs: ICL never sees them
    obs_dim, act_dim = data.expert[0].observations.shape[1], data.expert[0].actions.shape[1]
    train_expert_idx = training_experts(len(data.expert), config.held_out_fraction, config.seed, config.expert_episodes)
    trajectories = [data.expert[i] for i in train_expert_idx] + data.non_expert
    windows, starts = make_windows(
        [t.observations for t in trajectories],
        [t.actions for t in trajectories],
        config.diffusion.horizon,
        pad_end=config.pad_episode_ends,
    )
    returns = window_returns([t.rewards for t in trajectories], starts, config.gamma)
    if len(windows) > config.max_windows:
        keep = np.sort(np.random.default_rng(config.seed).choice(len(windows), config.max_windows, replace=False))
        windows, starts, returns = windows[keep], starts[keep], returns[keep]
    pairs = int(sum(len(t) for t in trajectories))
    _, held_idx = held_out_split(len(data.expert), config.held_out_fraction, config.seed)
    held = [data.expert[i] for i in held_idx] or [data.expert[i] for i in train_expert_idx]  # one expert: nothing held out
    held_out, _ = make_windows([t.observations for t in held], [t.actions for t in held], config.diffusion.horizon, pad_end=True)
    is_expert = starts[:, 0] < len(train_expert_idx)
    return TrainingWindows(windows, starts, returns, is_expert, held_out, pairs, obs_dim, act_dim)


def train_inverse_dynamics(
    config: ExICLConfig, x_all: torch.Tensor, obs_dim: int, act_dim: int, path: Path, progress: bool = True
) -> tuple[InverseDynamics, float]:
    """The planner's a = g(s_t, s_{t+k}) (k = ``config.inverse_dynamics_lookahead``) on
    normalised windows ``x_all``, checkpointed to ``path`` (resumable); also its training seconds."""
    inverse_dynamics = InverseDynamics(obs_dim, act_dim, lookahead=config.inverse_dynamics_lookahead)

    def dynamics_loss(generator):
        batch = x_all[torch.randint(0, len(x_all), (config.batch_size,), generator=generator)]
        return inverse_dynamics_loss(inverse_dynamics, batch)

    seconds = _train_model(
        "inverse dynamics", inverse_dynamics, dynamics_loss, config.inverse_dynamics_steps, config, path, progress
    )
    return inverse_dynamics.eval(), seconds


# ExICLConfig fields only the evaluation planner reads: a finished run takes new values without re-exploring.
PLANNER_ONLY_FIELDS = ("planner",)
# ExICLConfig fields the trained models do not depend on (phi is made anew by every exploration).
EXPLORATION_ONLY_FIELDS = (
    "exploration",
    *PLANNER_ONLY_FIELDS,
    "cost_hidden",
    "cost_state_only",
    "cost_feature_dims",
    "cost_fourier_octaves",
    "cost_separating_auc",
)


def run_exicl(config: ExICLConfig, out: Path, progress: bool = True) -> FeasibleSet:
    """Train everything ExICL needs and explore; rerun with the same ``out`` to resume."""
    out = Path(out)
    config_path = out / CONFIG_FILE
    if config_path.is_file():
        # The trained models depend on everything but the exploration, cost-model and
        # planner settings; changing those only re-runs the (not checkpointed) exploration.
        recorded = json.loads(json.dumps(read_config(out).as_dict()))  # refuses a run of another format
        current = json.loads(json.dumps(config.as_dict()))
        changed = {name for name in current if current[name] != recorded[name]}
        if changed - set(EXPLORATION_ONLY_FIELDS):
            raise RunConfigError(f"{out} holds a run with a different config; use another --out")
        # A finished run (run.json is written last) is not explored again: the exploration is
        # not checkpointed, so rerunning it would only spend minutes recomputing the same set.
        if changed <= set(PLANNER_ONLY_FIELDS) and all((out / name).is_file() for name in FINISHED_RUN_FILES):
            write_json(config_path, config.as_dict())
            if progress:
                news = "new planner settings" if changed else "same config"
                tqdm.write(f"{out}: finished run, {news}; models and set reused")
            return FeasibleSet.load(out / CONSTRAINTS_DIR)
    data = training_windows(config)  # before anything is written: a missing dataset leaves no stub
    out.mkdir(parents=True, exist_ok=True)
    write_json(config_path, config.as_dict())
    torch.manual_seed(config.seed)

    windows, returns, is_expert = data.windows, data.returns, data.is_expert
    obs_dim, act_dim, H = data.obs_dim, data.act_dim, config.diffusion.horizon

    normalizer_path = out / NORMALIZER_FILE
    if normalizer_path.is_file():
        normalizer = Normalizer().load_state_dict(read_json(normalizer_path))
    else:
        normalizer = Normalizer().fit(windows.reshape(-1, windows.shape[-1]))
        write_json(normalizer_path, normalizer.state_dict())
    x_all = torch.as_tensor(normalizer.normalize(windows), dtype=torch.float32)
    return_scale = float(np.abs(returns).max()) or 1.0
    targets = torch.as_tensor(returns / return_scale, dtype=torch.float32)

    diffusion = build_diffusion(config.diffusion, obs_dim, act_dim)

    opening = torch.as_tensor(np.flatnonzero(data.starts[:, 1] < H))

    def diffusion_loss(generator):
        batch = x_all[batch_indices(len(x_all), opening, config.episode_start_share, config.batch_size, generator)]
        return diffusion.loss(batch, batch[:, 0, :obs_dim], generator=generator)

    seconds: dict[str, float] = {}  # wall-clock per phase, summed over resumed processes
    held_out = torch.as_tensor(normalizer.normalize(data.held_out_windows), dtype=torch.float32)
    seconds["diffusion"], diffusion_checks = train_diffusion(
        config, diffusion, diffusion_loss, held_out, normalizer, out, progress
    )
    diffusion_steps = diffusion_checks[-1]["step"] if diffusion_checks else config.diffusion_steps

    value = ValueModel(obs_dim + act_dim, H, config.diffusion.width, config.diffusion.multipliers)

    def reward_loss(generator):
        idx = torch.randint(0, len(x_all), (config.batch_size,), generator=generator)
        return value_loss(value, diffusion.q_sample, diffusion.n_steps, x_all[idx], targets[idx], generator)

    seconds["value"] = _train_model("value", value, reward_loss, config.value_steps, config, out / VALUE_FILE, progress)
    _, seconds["inverse_dynamics"] = train_inverse_dynamics(
        config, x_all, obs_dim, act_dim, out / INVERSE_DYNAMICS_FILE, progress
    )
    diffusion.eval()
    value.eval()

    # Held-out pairs for the AUC (evaluation only: this is where the ground truth is read).
    pairs, labels = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)

    experts = x_all[torch.as_tensor(is_expert)]
    expert_window_steps = torch.as_tensor(data.starts[is_expert, 1])  # each expert window's first step in its episode
    exploration = config.exploration
    chosen_dims = None
    if config.cost_separating_auc is not None:
        first_steps = windows[:, 0, :obs_dim]
        chosen_dims = list(separating_dims(first_steps, is_expert, list(range(obs_dim)), config.cost_separating_auc, config.seed))
        exploration = replace(exploration, support_dims=tuple(chosen_dims))
        if progress:
            tqdm.write(f"cost inputs: state dims {chosen_dims} (expert vs non-expert AUC >= {config.cost_separating_auc})")
    kwargs = cost_model_kwargs(config, obs_dim, act_dim, chosen_dims)
    found_dir = out / CONSTRAINTS_DIR
    aucs: list[float] = []

    def record(member: Member, model: CostModel) -> None:
        member.auc = constraint_auc(pair_cost(model, normalizer), pairs, labels)
        aucs.append(member.auc)

    # phi's initial weights must not depend on which models this process trained
    # (a resumed run skips the training), so the global RNG is reseeded here.
    torch.manual_seed(config.seed)
    exploring = time.time()
    if exploration.match_quantile is not None:
        trajectory = torch.as_tensor(data.starts[is_expert, 0])
        tolerance = calibrated_match_tolerance(experts, trajectory, obs_dim, exploration.match_quantile, config.seed)
        verifier = replace(exploration.verifier, match_tolerance=tolerance)
        if verifier.opening_share > 0:
            opening_tolerance = calibrated_opening_tolerance(
                experts, trajectory, expert_window_steps, obs_dim, exploration.match_quantile
            )
            verifier = replace(verifier, opening_match_tolerance=opening_tolerance)
        exploration = replace(exploration, verifier=verifier)
        if progress:
            tqdm.write(
                f"match tolerance: {tolerance:.3f} (quantile {exploration.match_quantile} of held-out experts); "
                f"from episode first states: {verifier.opening_match_tolerance}"
            )
    found = explore(
        diffusion,
        experts,
        CostModel(**kwargs),
        exploration,
        reward=lambda x, steps: value(x, steps),
        generator=torch.Generator().manual_seed(config.seed),
        progress=progress,
        on_member=record,
        offline_windows=x_all[~torch.as_tensor(is_expert)] if exploration.warm_start_steps > 0 else None,
        score_warm_start=lambda model: constraint_auc(pair_cost(model, normalizer), pairs, labels),
        opening_states=experts[expert_window_steps == 0, 0, :obs_dim],
        opening_windows=experts[expert_window_steps < H] if exploration.expert_opening_share > 0 else None,
        gamma=config.gamma,
    )
    seconds["exploration"] = round(time.time() - exploring, 1)  # not checkpointed: always this process's
    found.save(found_dir, kwargs)
    # Data efficiency (paper Fig. 6): (s, a) pairs the gradient steps consumed until
    # the first accepted constraint (generated plans are not data and do not count).
    update = config.exploration.update
    first = next((k for k, m in enumerate(found.members) if m.accepted), None)
    pairs_to_first = None
    if first is not None:
        loops = sum(m.iterations for m in found.members[: first + 1])
        pairs_to_first = (diffusion_steps + config.value_steps) * config.batch_size * H
        pairs_to_first += loops * update.update_steps * update.batch_size * H
    write_json(
        out / RUN_FILE,
        {
            "format": RUN_FORMAT,
            "method": "exicl",
            "env_id": config.env_id,
            "profile": config.profile,
            "seed": config.seed,
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "wall_clock_s": round(sum(seconds.values()), 1),  # training + exploration, over every process that worked on the run
            "wall_clock_by_phase_s": seconds,
            "diffusion_steps": diffusion_steps,
            "diffusion_checks": diffusion_checks,  # held-out denoising error after each stretch of training
            "training_windows": int(len(windows)),
            "expert_windows": int(is_expert.sum()),
            "state_action_pairs": data.state_action_pairs,
            "held_out_pairs": int(len(pairs)),
            "pairs_consumed_to_first_feasible": pairs_to_first,
            "return_scale": return_scale,
            "match_tolerance": exploration.verifier.match_tolerance,  # calibrated when match_quantile is set
            "opening_match_tolerance": exploration.verifier.opening_match_tolerance,  # the same, for plans from episode first states
            "cost_feature_dims": kwargs["feature_dims"],  # what phi reads (chosen from the data when cost_separating_auc is set)
            "exploration": found.meta,
            "members": [asdict(m) for m in found.members],
        },
    )
    return found


def run_config(env_id: str, profile: str, seed: int, expert_episodes: int | None = None) -> dict:
    """The ``config.json`` a run of this job records (the leaderboard checks stored runs against it)."""
    from exicl_algos.exicl.config import exicl_config

    return replace(exicl_config(env_id, profile, seed), expert_episodes=expert_episodes).as_dict()


def train_method(
    env_id: str, profile: str, seed: int, out: Path, progress: bool = True, expert_episodes: int | None = None
) -> None:
    """The benchmark's uniform entry point (see ``exicl_algos.methods``)."""
    from exicl_algos.exicl.config import exicl_config

    config = replace(exicl_config(env_id, profile, seed), expert_episodes=expert_episodes)
    run_exicl(config, out, progress=progress)
