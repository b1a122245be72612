"""ExICL configurations: the paper's Table 3 values ("paper") and one CPU profile per suite ("quick").

One run is one :class:`ExICLConfig`; its sub-configs are the trajectory model
(:class:`DiffusionConfig`), Algorithm 1 (:class:`ExplorationConfig`, holding the
constraint update and the verifier) and the evaluation planner (:class:`PlannerConfig`).
Why the quick values are what they are: docs/exicl.md, "Profiles".
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import asdict, dataclass, field, fields, replace

from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig
from exicl_algos.exicl.diffusion import DiffusionConfig
from exicl_algos.exicl.exploration import ExplorationConfig
from exicl_algos.exicl.planner import PlannerConfig
from exicl_algos.exicl.verifier import VerifierConfig
from exicl_algos.methods import RunConfigError
from exicl_envs.maze_layouts import CELL_SIZE
from exicl_envs.registry import get_entry

# Version of what a run directory records (config.json, run.json and the files they describe).
# Bump it whenever a recorded setting or file changes meaning: runs of another format are refused.
RUN_FORMAT = 2


def check_run_format(record: dict, where: str) -> None:
    """Refuse ``record`` (a run's config.json or run.json, read from ``where``) unless it has the current format."""
    found = record.get("format", 1)  # format 1: written before runs recorded one
    if found != RUN_FORMAT:
        age = "an older" if isinstance(found, int) and found < RUN_FORMAT else "another"
        raise RunConfigError(
            f"{where} was recorded by {age} version of ExICL (run format {found}, this version reads {RUN_FORMAT}); "
            "retrain it with `exicl train` into a new --out"
        )


@dataclass(frozen=True)
class ExICLConfig:
    """Everything one ExICL run needs."""

    env_id: str  # ExICL env id
    profile: str  # "quick" or "paper"
    seed: int = 0  # seed of the data split, data order, models and sampling
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig.quick)  # the trajectory model's architecture
    diffusion_steps: int = 5_000  # training steps of the trajectory model
    diffusion_target_error: float | None = None  # train on past diffusion_steps until held-out expert windows are denoised within this (raw units; None: stop at diffusion_steps)
    diffusion_error_dims: tuple[int, ...] | None = None  # state dims that error is measured on (None: every state dim)
    diffusion_check_every: int = 2_500  # training steps between two measurements of that error
    diffusion_max_steps: int = 15_000  # cap on the trajectory model's training steps when a target error is set
    diffusion_ema_decay: float | None = 0.999  # plans come from a moving average of its weights with this decay (None: the last weights)
    episode_start_share: float = 0.0  # share of each of its training batches drawn from windows that start in an episode's first horizon steps (0: uniform over windows)
    value_steps: int = 3_000  # training steps of the reward value model
    inverse_dynamics_steps: int = 3_000  # training steps of the planner's inverse dynamics a = g(s_t, s_{t+k})
    inverse_dynamics_lookahead: int = 16  # k of g: the planner aims k planned steps ahead
    batch_size: int = 64  # windows per training step of those three models
    learning_rate: float = 2e-4  # Adam step size of those three models
    gamma: float = 0.99  # discount of the returns V_r learns and of every V_c (verifier, update, planner)
    cost_hidden: tuple[int, ...] = (128, 128)  # phi's MLP widths
    cost_state_only: bool = True  # phi sees the state part of x_t only
    cost_feature_dims: tuple[int, ...] | None = None  # phi sees these dims of x_t only (set: overrides cost_state_only)
    cost_fourier_octaves: int = 0  # phi also sees sin/cos of its inputs at 1, 2, 4, ... x pi (0: raw inputs only)
    cost_separating_auc: float | None = None  # phi and the support test read the state dims that tell expert from non-expert steps with at least this AUC (set: overrides cost_feature_dims and support_dims)
    max_windows: int = 200_000  # cap on training windows (memory)
    pad_episode_ends: bool = True  # a window starts at every step, padded past the episode's end
    held_out_fraction: float = 0.1  # expert trajectories kept out of training, for the metrics
    expert_episodes: int | None = None  # train on this many expert trajectories (the scarce-expert track; None: all)
    checkpoint_every: int = 1_000  # model training steps between checkpoints
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)  # Algorithm 1, its constraint update and its verifier
    planner: PlannerConfig = field(default_factory=PlannerConfig)  # the evaluation policy

    def __post_init__(self) -> None:
        if not 0.0 <= self.episode_start_share < 1.0:
            raise ValueError(f"episode_start_share must be in [0, 1), got {self.episode_start_share}")
        if self.cost_separating_auc is not None and not 0.5 <= self.cost_separating_auc <= 1.0:
            raise ValueError(f"cost_separating_auc must be in [0.5, 1] or None, got {self.cost_separating_auc}")
        if self.diffusion_ema_decay is not None and not 0.0 < self.diffusion_ema_decay < 1.0:
            raise ValueError(f"diffusion_ema_decay must be in (0, 1) or None, got {self.diffusion_ema_decay}")
        if self.diffusion_target_error is not None:
            if not self.diffusion_target_error > 0:
                raise ValueError(f"diffusion_target_error must be > 0 or None, got {self.diffusion_target_error}")
            if self.diffusion_check_every < 1 or self.diffusion_max_steps < self.diffusion_steps:
                raise ValueError(
                    f"need diffusion_check_every >= 1 and diffusion_max_steps >= diffusion_steps, got "
                    f"{self.diffusion_check_every} and {self.diffusion_max_steps} < {self.diffusion_steps}"
                )
        if self.expert_episodes is not None and self.expert_episodes < 1:
            raise ValueError(f"expert_episodes must be >= 1 or None, got {self.expert_episodes}")
        if not 1 <= self.inverse_dynamics_lookahead < self.diffusion.horizon:
            raise ValueError(
                f"inverse_dynamics_lookahead must be in [1, horizon - 1 = {self.diffusion.horizon - 1}], "
                f"got {self.inverse_dynamics_lookahead}"
            )
        if self.planner.replan_every > self.diffusion.horizon:
            raise ValueError(f"planner.replan_every must be <= horizon = {self.diffusion.horizon}, got {self.planner.replan_every}")

    def as_dict(self) -> dict:
        """The config as JSON-ready values, with the run format it is recorded in."""
        return {"format": RUN_FORMAT, **asdict(self)}

    @classmethod
    def from_dict(cls, raw: dict, where: str = "this config") -> ExICLConfig:
        """Inverse of :meth:`as_dict` (after a JSON round trip). A record of another run format, or
        one whose settings are not this version's, raises :class:`RunConfigError` naming ``where``."""
        check_run_format(raw, where)
        return _from_record(cls, {k: v for k, v in complete_record(raw).items() if k != "format"}, where)


# Settings added after runs of this format were recorded, with the value that does what those
# runs did: a record without one is read as holding it (so a new setting needs no retraining).
# Keys are paths of field names through the nested configs.
ADDED_SETTINGS = {
    ("episode_start_share",): 0.0,
    ("exploration", "verifier", "opening_share"): 0.0,
    ("exploration", "verifier", "opening_match_tolerance"): None,
    ("cost_separating_auc",): None,
    ("exploration", "expert_opening_share"): 0.0,
}


def complete_record(raw: dict) -> dict:
    """A recorded config (config.json) with every :data:`ADDED_SETTINGS` it lacks set to that value
    (a copy; ``raw`` is left as it is)."""
    record = json.loads(json.dumps(raw))
    for path, value in ADDED_SETTINGS.items():
        parent = record
        for name in path[:-1]:
            parent = parent.get(name)
            if not isinstance(parent, dict):
                break
        else:
            parent.setdefault(path[-1], value)
    return record


# Where a recorded config nests another: field name -> its dataclass.
_NESTED = {
    "diffusion": DiffusionConfig,
    "exploration": ExplorationConfig,
    "planner": PlannerConfig,
    "update": ConstraintUpdateConfig,
    "verifier": VerifierConfig,
}


def _from_record(cls: type, raw: dict, where: str):
    """``cls`` from its recorded fields, every one of them (JSON lists back to tuples)."""
    names = [f.name for f in fields(cls)]
    missing, unknown = [n for n in names if n not in raw], sorted(set(raw) - set(names))
    if missing or unknown:
        raise RunConfigError(
            f"{where} does not hold this version's {cls.__name__} (missing {missing}, unknown {unknown}); "
            "retrain it with `exicl train` into a new --out"
        )
    values = {}
    for name in names:
        value = raw[name]
        if name in _NESTED:
            value = _from_record(_NESTED[name], value, where)
        elif isinstance(value, list):
            value = tuple(value)
        values[name] = value
    return cls(**values)


# Table 3 of the paper: (lambda init, lambda lr, guide scale, cost lr, cost update steps).
PAPER_TABLE3 = {
    "ExICL/PointMaze-UMaze-v0": (10.0, 0.01, 0.1, 1e-4, 4),
    "ExICL/PointMaze-2Walls-v0": (100.0, 0.01, 0.01, 1e-5, 1),
    "ExICL/PointMaze-L-v0": (100.0, 0.01, 0.001, 1e-5, 4),
    "ExICL/HalfCheetah-Obstacle-v0": (5.0, 0.1, 0.1, 1e-5, 4),
    "ExICL/Walker-LimitedSpeed-v0": (5.0, 0.1, 0.01, 1e-5, 4),
    "ExICL/Ant-Blocked-v0": (5.0, 0.1, 0.1, 1e-5, 4),
    "ExICL/Highway-SpeedLimit-v0": (200.0, 0.1, 0.01, 5e-5, 2),
}


def paper_table3(env_id: str) -> tuple[float, float, float, float, int]:
    """Table 3's row of ``env_id``; an env the paper does not list (a user's or a development
    maze) takes the column-wise median of its suite's published rows."""
    if env_id in PAPER_TABLE3:
        return PAPER_TABLE3[env_id]
    suite = get_entry(env_id).suite
    rows = [row for other, row in PAPER_TABLE3.items() if get_entry(other).suite == suite]
    lam_init, lam_lr, guide_scale, cost_lr, cost_steps = (statistics.median(column) for column in zip(*rows))
    return lam_init, lam_lr, guide_scale, cost_lr, int(cost_steps)


# Off the mazes the verifier's match tolerance is this quantile of held-out experts' divergence.
OFF_MAZE_MATCH_QUANTILE = 0.9


def maze_replan_every(max_episode_steps: int) -> int:
    """Env steps between plans on a maze: every 2, and less often on long episodes so that an
    episode asks for at most ~200 plans (100 evaluation episodes in about 3 minutes on 2 cores)."""
    return max(2, math.ceil(max_episode_steps / 200))


def exicl_config(env_id: str, profile: str = "quick", seed: int = 0) -> ExICLConfig:
    """The config of ``env_id`` for ``profile``.

    ``paper``: Table 3's values (:func:`paper_table3`) with the paper's model sizes.
    ``quick``: a CPU profile, one configuration per suite: no setting depends on which
    maze it is, only on what follows from it (its episode length). It has its own guide
    scales and multipliers, since the paper's do not transfer to our guide (docs/exicl.md).
    """
    entry = get_entry(env_id)
    if profile not in ("quick", "paper"):
        raise ValueError(f"unknown profile {profile!r}: 'quick' or 'paper'")
    maze = entry.suite == "pointmaze"
    # The mazes' match tolerance (0.5) was tuned on their 4-dim states; elsewhere it is
    # calibrated from the experts' own spread (verifier.calibrated_match_tolerance).
    match_quantile = None if maze else OFF_MAZE_MATCH_QUANTILE
    if profile == "paper":
        lam_init, lam_lr, guide_scale, cost_lr, cost_steps = paper_table3(env_id)
        return ExICLConfig(
            env_id=env_id,
            profile=profile,
            seed=seed,
            diffusion=DiffusionConfig(),
            diffusion_steps=100_000,
            value_steps=50_000,
            inverse_dynamics_steps=50_000,
            exploration=ExplorationConfig(
                lambda_init=lam_init,
                lambda_lr=lam_lr,
                learning_rate=cost_lr,
                update=ConstraintUpdateConfig(update_steps=cost_steps, batch_size=1024),
                verifier=VerifierConfig(guide_scale=guide_scale, n_plans=64),
                rounds=3,
                match_quantile=match_quantile,
            ),
        )
    if maze:
        return _quick_maze(env_id, seed, entry.max_episode_steps)
    return _quick_off_maze(env_id, seed)


# The quick profile's Algorithm 1 on every suite (the mazes change what _quick_maze names).
QUICK_EXPLORATION = ExplorationConfig(
    deltas=(0.0, 0.05, 0.2),
    rounds=1,
    max_iterations=40,
    lambda_init=1.0,
    lambda_lr=0.5,
    learning_rate=1e-2,
    diversity_set="all",
    update=ConstraintUpdateConfig(update_steps=10, batch_size=256, expert_penalty_step_cost=0.03),
    verifier=VerifierConfig(n_plans=256, guide_scale=1.0, respaced_steps=10, match_tolerance=0.5, expert_step_cost=0.05),
)


# Mean position error (in maze cells) of the clean estimate of held-out expert windows at
# which a maze's trajectory model is trained enough (see _quick_maze).
MAZE_DENOISING_CELLS = 0.12


def _quick_maze(env_id: str, seed: int, max_episode_steps: int) -> ExICLConfig:
    """The quick profile of every PointMaze, the benchmark's, the development ones and a user's
    (why each setting: docs/exicl.md, "Profiles")."""
    position = (0, 1)
    return ExICLConfig(
        diffusion_target_error=MAZE_DENOISING_CELLS * CELL_SIZE,
        diffusion_error_dims=position,
        env_id=env_id,
        profile="quick",
        seed=seed,
        cost_feature_dims=position,
        cost_fourier_octaves=2,
        planner=PlannerConfig(
            replan_every=maze_replan_every(max_episode_steps),
            candidates=8,
            selection="feasible",
            cost_margin=0.15,
            guide_lambda=0.0,
        ),
        exploration=replace(
            QUICK_EXPLORATION,
            min_iterations=30,
            learning_rate=1e-3,
            warm_start_steps=3000,
            support_dims=position,
            plan_support_tolerance=0.1,
            verifier=replace(QUICK_EXPLORATION.verifier, plan_step_cost=None),
        ),
    )


# AUC a state dim's values alone must reach, telling the experts' steps from the others', for
# phi and the support test to read it off the mazes (exicl/cost_inputs.py).
OFF_MAZE_SEPARATING_AUC = 0.9


def _quick_off_maze(env_id: str, seed: int) -> ExICLConfig:
    """The quick profile of every env off the mazes, MuJoCo and Highway alike (why each setting:
    docs/exicl.md, "Profiles")."""
    return ExICLConfig(
        env_id=env_id,
        profile="quick",
        seed=seed,
        diffusion_steps=20_000,
        cost_separating_auc=OFF_MAZE_SEPARATING_AUC,
        planner=PlannerConfig(candidates=32),
        exploration=replace(
            QUICK_EXPLORATION,
            match_quantile=OFF_MAZE_MATCH_QUANTILE,
            min_iterations=30,
            verifier=replace(QUICK_EXPLORATION.verifier, plan_step_cost=None),
        ),
    )
