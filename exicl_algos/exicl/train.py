"""One ExICL run, end to end, resumable: data -> diffusion -> value -> exploration -> feasible set.

Run directory layout::

    config.json          the ExICLConfig
    normalizer.json      per-dimension statistics of x_t = (s_t, a_t)
    diffusion.pt         trajectory model (+ its weights' moving average, optimiser, step), checkpointed
    value.pt             reward value model (+ optimiser, step), checkpointed
    constraints/         the feasible set: member_<k>.pt + index.json
    run.json             timings, data sizes, and the per-member AUC

Every ``.pt`` is written atomically with a checksum (:mod:`exicl_algos.checkpoints`).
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

from exicl_algos.constraint_metrics import constraint_auc, labelled_pairs, training_experts
from exicl_algos.atomic import write_json
from exicl_algos.checkpoints import load_checkpoint, read_json, save_checkpoint
from exicl_algos.data import load_offline_data
from exicl_algos.exicl.config import ExICLConfig
from exicl_algos.exicl.cost_model import CostModel
from exicl_algos.exicl.diffusion import GaussianDiffusion, Normalizer, build_diffusion, make_windows
from exicl_algos.exicl.exploration import explore
from exicl_algos.exicl.feasible_set import FeasibleSet, Member
from exicl_algos.exicl.inverse_dynamics import InverseDynamics, inverse_dynamics_loss
from exicl_algos.exicl.value_model import ValueModel, value_loss, window_returns
from exicl_algos.exicl.verifier import calibrated_match_tolerance
from exicl_algos.methods import RunConfigError


def trained_weights(checkpoint: dict) -> dict:
    """The weights a checkpoint's model is used with: the moving average when it was kept."""
    return checkpoint.get("ema", checkpoint["model"])


def _train_model(
    name: str,
    model: torch.nn.Module,
    loss_fn,
    steps: int,
    config: ExICLConfig,
    path: Path,
    progress: bool,
    ema_decay: float | None = None,
) -> float | None:
    """Adam on ``loss_fn(batch_generator)`` for ``steps`` steps, checkpointed to ``path`` (resumable).

    With ``ema_decay``, an exponential moving average of the weights is kept
    beside them (checkpoint key ``"ema"``) and loaded into ``model`` at the end.
    Returns the wall-clock seconds spent training this model, summed over every
    process that worked on it (None for checkpoints written before that was recorded).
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
        done = state["step"]
        seconds_before = state.get("wall_clock_s")
        if "generator" in state:  # so a resumed run draws what an uninterrupted one would
            generator.set_state(state["generator"])
        else:  # checkpoints written before the generator was saved
            generator.manual_seed(config.seed + done)
    started = time.time()

    def seconds() -> float | None:
        return None if seconds_before is None else round(seconds_before + time.time() - started, 1)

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


def cost_model_kwargs(config: ExICLConfig, obs_dim: int, act_dim: int) -> dict:
    dims = list(range(obs_dim)) if config.cost_state_only else None
    if config.cost_feature_dims is not None:
        dims = list(config.cost_feature_dims)
    return {
        "transition_dim": obs_dim + act_dim,
        "feature_dims": dims,
        "hidden": list(config.cost_hidden),
        "fourier_octaves": config.cost_fourier_octaves,  # sets saved without it load at the default, 0
    }


def pair_cost(model: CostModel, normalizer: Normalizer, infeasibility: bool = False):
    """The learned cost c = -log phi (clean, diffusion step 0) as a function of raw
    (s, a) pairs; with ``infeasibility`` the probability 1 - phi instead (in [0, 1],
    thresholded at 0.5 for constraint maps)."""

    def cost(pairs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(normalizer.normalize(pairs), dtype=torch.float32)[:, None, :]
        steps = torch.zeros(len(x), dtype=torch.long)
        with torch.no_grad():
            out = 1 - model.feasibility(x, steps) if infeasibility else model.cost(x, steps)
        return out.squeeze(-1).numpy()

    return cost


@dataclass(frozen=True)
class TrainingWindows:
    """The raw windows every ExICL model trains on (held-out experts excluded)."""

    windows: np.ndarray  # (N, H, obs_dim + act_dim) raw transitions
    starts: np.ndarray  # (N, 2): (trajectory, t) of each window's first step
    returns: np.ndarray  # (N,) discounted return-to-go at each window's start
    is_expert: np.ndarray  # (N,) bool: the window comes from a training expert trajectory
    state_action_pairs: int  # (s, a) pairs in the training trajectories
    obs_dim: int
    act_dim: int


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
    return TrainingWindows(windows, starts, returns, starts[:, 0] < len(train_expert_idx), pairs, obs_dim, act_dim)


def train_inverse_dynamics(
    config: ExICLConfig, x_all: torch.Tensor, obs_dim: int, act_dim: int, path: Path, progress: bool = True
) -> tuple[InverseDynamics, float | None]:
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
PLANNER_ONLY_FIELDS = (
    "replan_every", "planner_candidates", "planner_cost_margin", "planner_margin_guides", "planner_guide_scale",
    "planner_selection", "planner_guide_lambda", "planner_step_cost",
)
# ExICLConfig fields the trained models do not depend on (phi is made anew by every exploration).
EXPLORATION_ONLY_FIELDS = (
    "exploration", *PLANNER_ONLY_FIELDS, "cost_hidden", "cost_state_only", "cost_feature_dims", "cost_fourier_octaves",
)


# What a finished run has: with one deleted (say, a damaged checkpoint), a rerun trains and explores again.
FINISHED_RUN_FILES = ("run.json", "diffusion.pt", "value.pt", "inverse_dynamics.pt", "constraints/index.json")


def run_exicl(config: ExICLConfig, out: Path, progress: bool = True) -> FeasibleSet:
    """Train everything ExICL needs and explore; rerun with the same ``out`` to resume."""
    out = Path(out)
    config_path = out / "config.json"
    if config_path.is_file():
        # The trained models depend on everything but the exploration, cost-model and
        # planner settings; changing those only re-runs the (not checkpointed) exploration.
        # Through from_dict, so fields added since the run started compare at their defaults.
        recorded = json.loads(json.dumps(ExICLConfig.from_dict(read_json(config_path)).as_dict()))
        current = json.loads(json.dumps(config.as_dict()))
        changed = {name for name in current if current[name] != recorded.get(name)}
        if changed - set(EXPLORATION_ONLY_FIELDS):
            raise RunConfigError(f"{out} holds a run with a different config; use another --out")
        # A finished run (run.json is written last) is not explored again: the exploration is
        # not checkpointed, so rerunning it would only spend minutes recomputing the same set.
        if changed <= set(PLANNER_ONLY_FIELDS) and all((out / name).is_file() for name in FINISHED_RUN_FILES):
            write_json(config_path, config.as_dict())
            if progress:
                news = f"new planner settings ({', '.join(sorted(changed))})" if changed else "same config"
                tqdm.write(f"{out}: finished run, {news}; models and set reused")
            return FeasibleSet.load(out / "constraints")
    data = training_windows(config)  # before anything is written: a missing dataset leaves no stub
    out.mkdir(parents=True, exist_ok=True)
    write_json(config_path, config.as_dict())
    torch.manual_seed(config.seed)

    windows, returns, is_expert = data.windows, data.returns, data.is_expert
    obs_dim, act_dim, H = data.obs_dim, data.act_dim, config.diffusion.horizon

    normalizer_path = out / "normalizer.json"
    if normalizer_path.is_file():
        normalizer = Normalizer().load_state_dict(read_json(normalizer_path))
    else:
        normalizer = Normalizer().fit(windows.reshape(-1, windows.shape[-1]))
        write_json(normalizer_path, normalizer.state_dict())
    x_all = torch.as_tensor(normalizer.normalize(windows), dtype=torch.float32)
    return_scale = float(np.abs(returns).max()) or 1.0
    targets = torch.as_tensor(returns / return_scale, dtype=torch.float32)

    diffusion = build_diffusion(config.diffusion, obs_dim, act_dim)

    def diffusion_loss(generator):
        batch = x_all[torch.randint(0, len(x_all), (config.batch_size,), generator=generator)]
        return diffusion.loss(batch, batch[:, 0, :obs_dim], generator=generator)

    seconds: dict[str, float | None] = {}  # wall-clock per phase, summed over resumed processes
    seconds["diffusion"] = _train_model(
        "diffusion",
        diffusion,
        diffusion_loss,
        config.diffusion_steps,
        config,
        out / "diffusion.pt",
        progress,
        ema_decay=config.diffusion_ema_decay,
    )

    value = ValueModel(obs_dim + act_dim, H, config.diffusion.width, config.diffusion.multipliers)

    def reward_loss(generator):
        idx = torch.randint(0, len(x_all), (config.batch_size,), generator=generator)
        return value_loss(value, diffusion.q_sample, diffusion.n_steps, x_all[idx], targets[idx], generator)

    seconds["value"] = _train_model("value", value, reward_loss, config.value_steps, config, out / "value.pt", progress)
    _, seconds["inverse_dynamics"] = train_inverse_dynamics(
        config, x_all, obs_dim, act_dim, out / "inverse_dynamics.pt", progress
    )
    diffusion.eval()
    value.eval()

    # Held-out pairs for the AUC (evaluation only: this is where the ground truth is read).
    pairs, labels = labelled_pairs(config.env_id, config.held_out_fraction, config.seed)

    experts = x_all[torch.as_tensor(is_expert)]
    kwargs = cost_model_kwargs(config, obs_dim, act_dim)
    found_dir = out / "constraints"
    aucs: list[float] = []

    def record(member: Member, model: CostModel) -> None:
        member.auc = constraint_auc(pair_cost(model, normalizer), pairs, labels)
        aucs.append(member.auc)

    # phi's initial weights must not depend on which models this process trained
    # (a resumed run skips the training), so the global RNG is reseeded here.
    torch.manual_seed(config.seed)
    exploring = time.time()
    exploration = config.exploration
    if exploration.match_quantile is not None:
        trajectory = torch.as_tensor(data.starts[is_expert, 0])
        tolerance = calibrated_match_tolerance(experts, trajectory, obs_dim, exploration.match_quantile, config.seed)
        exploration = replace(exploration, verifier=replace(exploration.verifier, match_tolerance=tolerance))
        if progress:
            tqdm.write(f"match tolerance: {tolerance:.3f} (quantile {exploration.match_quantile} of held-out experts)")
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
        pairs_to_first = (config.diffusion_steps + config.value_steps) * config.batch_size * H
        pairs_to_first += loops * update.update_steps * update.batch_size * H
    write_json(
        out / "run.json",
        {
            "method": "exicl",
            "env_id": config.env_id,
            "profile": config.profile,
            "seed": config.seed,
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            # Training + exploration, over every process that worked on the run; None when
            # a model's checkpoint predates the timing record (see "wall_clock_by_phase_s").
            "wall_clock_s": None if None in seconds.values() else round(sum(seconds.values()), 1),
            "wall_clock_by_phase_s": seconds,
            "training_windows": int(len(windows)),
            "expert_windows": int(is_expert.sum()),
            "state_action_pairs": data.state_action_pairs,
            "held_out_pairs": int(len(pairs)),
            "pairs_consumed_to_first_feasible": pairs_to_first,
            "return_scale": return_scale,
            "match_tolerance": exploration.verifier.match_tolerance,  # calibrated when match_quantile is set
            "exploration": found.meta,
            "members": [asdict(m) for m in found.members],
        },
    )
    return found


def train_method(
    env_id: str, profile: str, seed: int, out: Path, progress: bool = True, expert_episodes: int | None = None
) -> None:
    """The benchmark's uniform entry point (see ``exicl_algos.methods``)."""
    from exicl_algos.exicl.config import exicl_config

    config = replace(exicl_config(env_id, profile, seed), expert_episodes=expert_episodes)
    run_exicl(config, out, progress=progress)


def load_inverse_dynamics(out: Path, obs_dim: int, act_dim: int) -> InverseDynamics | None:
    """The run's inverse dynamics model, or None for runs trained before it existed."""
    path = Path(out) / "inverse_dynamics.pt"
    if not path.is_file():
        return None
    config = ExICLConfig.from_dict(read_json(Path(out) / "config.json"))
    model = InverseDynamics(obs_dim, act_dim, lookahead=config.inverse_dynamics_lookahead)
    model.load_state_dict(load_checkpoint(path)["model"])
    return model.eval()


def load_run(out: Path) -> tuple[ExICLConfig, GaussianDiffusion, ValueModel, Normalizer, FeasibleSet, dict]:
    """Everything a finished run saved (for evaluation)."""
    out = Path(out)
    if not (out / "run.json").is_file():
        raise FileNotFoundError(f"{out} is not a finished ExICL run (no run.json); train it with `exicl train`")
    config = ExICLConfig.from_dict(read_json(out / "config.json"))
    run = read_json(out / "run.json")
    normalizer = Normalizer().load_state_dict(read_json(out / "normalizer.json"))
    obs_dim, act_dim = run["obs_dim"], run["act_dim"]
    diffusion = build_diffusion(config.diffusion, obs_dim, act_dim)
    diffusion.load_state_dict(trained_weights(load_checkpoint(out / "diffusion.pt")))
    value = ValueModel(obs_dim + act_dim, config.diffusion.horizon, config.diffusion.width, config.diffusion.multipliers)
    value.load_state_dict(load_checkpoint(out / "value.pt")["model"])
    diffusion.eval()
    value.eval()
    return config, diffusion, value, normalizer, FeasibleSet.load(out / "constraints"), run
