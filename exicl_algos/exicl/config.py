"""ExICL configurations: the paper's Table 3 values ("paper") and one CPU profile per suite ("quick")."""

from __future__ import annotations

import math
import statistics
from dataclasses import asdict, dataclass, field, replace

from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig
from exicl_algos.exicl.diffusion import DiffusionConfig
from exicl_algos.exicl.exploration import ExplorationConfig
from exicl_algos.exicl.verifier import VerifierConfig, check_plan_selection
from exicl_envs.registry import get_entry


@dataclass(frozen=True)
class ExICLConfig:
    """Everything one ExICL run needs."""

    env_id: str  # ExICL env id
    profile: str  # "quick" or "paper"
    seed: int = 0  # seed of data order, models and sampling
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig.quick)  # trajectory model
    diffusion_steps: int = 5_000  # training steps of the trajectory model
    diffusion_ema_decay: float | None = 0.999  # plans come from a moving average of its weights (None: the last weights)
    value_steps: int = 3_000  # training steps of the reward value model
    inverse_dynamics_steps: int = 3_000  # training steps of the planner's inverse dynamics a = g(s, s')
    inverse_dynamics_lookahead: int = 16  # k of a = g(s_t, s_{t+k}): the planner aims k planned steps ahead (results/planner_sweep)
    batch_size: int = 64  # windows per training step
    learning_rate: float = 2e-4  # Adam step size of diffusion and value models
    gamma: float = 0.99  # discount of returns and cost values
    cost_hidden: tuple[int, ...] = (128, 128)  # cost model MLP widths
    cost_state_only: bool = True  # phi sees the state only (all constraints here are on states)
    cost_feature_dims: tuple[int, ...] | None = None  # phi sees these dims of x_t only (set: overrides cost_state_only)
    cost_fourier_octaves: int = 0  # phi also sees sin/cos of its inputs at 1, 2, 4, ... x pi (0: raw inputs only)
    max_windows: int = 200_000  # cap on training windows (memory)
    pad_episode_ends: bool = True  # a window at every step, padded past episode ends (short episodes count fully)
    held_out_fraction: float = 0.1  # trajectories kept out of training, for the AUC
    expert_episodes: int | None = None  # train on this many expert trajectories (the scarce-expert track; None: all)
    replan_every: int = 2  # planner: env steps between plans (results/planner_ablation.md)
    planner_candidates: int = 4  # planner: guided plans per replanning; it follows the best by V_r - lambda V_c
    planner_cost_margin: float = 0.0  # planner: each planned step pays the worst cost within this normalised distance (planner.planner_cost; 0: off)
    planner_guide_scale: float | None = None  # planner: guidance step size (None: the verifier's, exploration.verifier.guide_scale)
    planner_margin_guides: bool = True  # planner: the margin shapes guidance as well as the choice among candidates (False: the choice only)
    planner_selection: str = "value"  # planner: best V_r - lambda V_c ("value"), any plan within the cost budget ("feasible") or the best V_r within it ("feasible_reward")
    planner_guide_lambda: float | None = None  # planner: lambda of the guide (None: the member's; 0: guide by V_r only)
    planner_step_cost: float | None = None  # planner: per-step cost of the budget that "feasible*" selections hold plans to (None: the verifier's plan_step_cost)
    checkpoint_every: int = 1_000  # model training steps between checkpoints
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)  # Algorithm 1

    def __post_init__(self) -> None:
        if self.diffusion_ema_decay is not None and not 0.0 < self.diffusion_ema_decay < 1.0:
            raise ValueError(f"diffusion_ema_decay must be in (0, 1) or None, got {self.diffusion_ema_decay}")
        if self.expert_episodes is not None and self.expert_episodes < 1:
            raise ValueError(f"expert_episodes must be >= 1 or None, got {self.expert_episodes}")
        if self.planner_cost_margin < 0:
            raise ValueError(f"planner_cost_margin must be >= 0, got {self.planner_cost_margin}")
        check_plan_selection(self.planner_selection, "planner_selection")
        if self.planner_guide_lambda is not None and self.planner_guide_lambda < 0:
            raise ValueError(f"planner_guide_lambda must be >= 0 or None, got {self.planner_guide_lambda}")
        if self.planner_step_cost is not None and not self.planner_step_cost > 0:
            raise ValueError(f"planner_step_cost must be > 0 or None, got {self.planner_step_cost}")
        if self.planner_guide_scale is not None and self.planner_guide_scale < 0:
            raise ValueError(f"planner_guide_scale must be >= 0 or None, got {self.planner_guide_scale}")
        if not 1 <= self.inverse_dynamics_lookahead < self.diffusion.horizon:
            raise ValueError(
                f"inverse_dynamics_lookahead must be in [1, horizon - 1 = {self.diffusion.horizon - 1}], "
                f"got {self.inverse_dynamics_lookahead}"
            )

    def as_dict(self) -> dict:
        return asdict(self)

    def planner_lambda(self, member_lambda: float) -> float:
        """The multiplier the evaluation planner guides with: ``planner_guide_lambda`` if set, else the member's."""
        return member_lambda if self.planner_guide_lambda is None else self.planner_guide_lambda

    def planner_verifier(self) -> VerifierConfig:
        """The sampling settings of the evaluation planner: the verifier's, with ``planner_guide_scale``
        and ``planner_step_cost`` where set."""
        verifier = self.exploration.verifier
        if self.planner_guide_scale is not None:
            verifier = replace(verifier, guide_scale=self.planner_guide_scale)
        if self.planner_step_cost is not None:
            verifier = replace(verifier, plan_step_cost=self.planner_step_cost)
        return verifier

    @classmethod
    def from_dict(cls, raw: dict) -> ExICLConfig:
        """Inverse of :meth:`as_dict` (after a JSON round trip: lists back to tuples)."""
        # Runs recorded before these fields existed: no lookahead, no weight average.
        raw = {"inverse_dynamics_lookahead": 1, "diffusion_ema_decay": None, **raw}
        exploration = dict(raw["exploration"])
        exploration["deltas"] = tuple(exploration["deltas"])
        if exploration.get("support_dims") is not None:
            exploration["support_dims"] = tuple(exploration["support_dims"])
        exploration["update"] = ConstraintUpdateConfig(**exploration["update"])
        exploration["verifier"] = VerifierConfig(**exploration["verifier"])
        diffusion = {"prediction": "x0", **raw["diffusion"]}  # runs recorded before v-prediction
        diffusion["multipliers"] = tuple(diffusion["multipliers"])
        return cls(
            **{
                **raw,
                "diffusion": DiffusionConfig(**diffusion),
                "cost_hidden": tuple(raw["cost_hidden"]),
                "cost_feature_dims": None if raw.get("cost_feature_dims") is None else tuple(raw["cost_feature_dims"]),
                "exploration": ExplorationConfig(**exploration),
            }
        )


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


def maze_replan_every(max_episode_steps: int) -> int:
    """Env steps between plans on a maze: every 2, and less often on long episodes so that an
    episode asks for at most ~200 plans (100 evaluation episodes in about 3 minutes on 2 cores)."""
    return max(2, math.ceil(max_episode_steps / 200))


def exicl_config(env_id: str, profile: str = "quick", seed: int = 0) -> ExICLConfig:
    """The config of ``env_id`` for ``profile``.

    ``paper``: Table 3's values (:func:`paper_table3`) with the paper's model sizes
    (width 32, (1,2,4,8)).
    ``quick``: a CPU profile, one configuration per suite: no setting depends on which
    maze it is, only on what is measured from it (its episode length). Because V_r and
    V_c are normalised in our guide and phi is learned with a larger step (docs/exicl.md:
    the paper's absolute guide scales and multipliers do not transfer), quick
    uses its own values. Its maze settings were assembled from studies on single benchmark
    mazes and then run unchanged on the development mazes with tuning seeds
    (``exicl_algos.protocol``; results/one_config/README.md).
    """
    entry = get_entry(env_id)
    if profile not in ("quick", "paper"):
        raise ValueError(f"unknown profile {profile!r}: 'quick' or 'paper'")
    maze = entry.suite == "pointmaze"
    # The mazes' match tolerance (0.5) was tuned on their 4-dim states; elsewhere it is
    # calibrated from the experts' own spread (verifier.calibrated_match_tolerance).
    match_quantile = None if maze else 0.9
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
    return ExICLConfig(
        env_id=env_id, profile=profile, seed=seed, exploration=replace(QUICK_EXPLORATION, match_quantile=match_quantile)
    )


# The quick profile's Algorithm 1 on every suite (the mazes change what _quick_maze names).
QUICK_EXPLORATION = ExplorationConfig(
    deltas=(0.0, 0.05, 0.2),
    rounds=1,
    max_iterations=40,
    lambda_init=1.0,
    lambda_lr=0.5,
    learning_rate=1e-2,
    diversity_set="all",
    update=ConstraintUpdateConfig(update_steps=10, batch_size=256, expert_step_cost=0.03),
    # VerifierConfig.candidates stays 1: on the mazes 4 raised every run's AUC but
    # left the planner worse on 2 of 4 runs (results/verifier_candidates/).
    verifier=VerifierConfig(n_plans=256, guide_scale=1.0, respaced_steps=10, match_tolerance=0.5, expert_step_cost=0.05),
)


def _quick_maze(env_id: str, seed: int, max_episode_steps: int) -> ExICLConfig:
    """The quick profile of every PointMaze, the benchmark's, the development ones and a user's.

    Why each setting (measured on single benchmark mazes, then checked unchanged on the
    development mazes with tuning seeds: results/one_config/README.md):

    * phi reads the ball's position (x, y) through 2 octaves of Fourier features: a plain
      MLP on (x, y) left thin constrained strips (the ends of 2Walls' bars) feasible.
    * Support weights are measured on the position, and phi is first fitted to the experts
      against the offline non-expert windows (warm start; reward-seeking plans alone carry
      too little evidence, results/update_budget/). The fit survives the loop only at the
      smaller step size (1e-2 undid it).
    * Plan evidence: every round runs at least 30 loops and weighs its plans from a tighter
      support tolerance (0.1 against the warm start's 0.3), so the loop sharpens phi where
      the ball brushes a constrained cell (results/plan_evidence/). Guided single plans do
      not keep out of that sharper phi, so the verifier does not require them to be
      feasible (plan_step_cost None); the planner, which picks among candidates and
      replans, does keep out.
    * psi compares each new constraint with every accepted member so far (Z across the
      deltas): with one round per delta, Algorithm 1's Z^delta would always be empty and
      the diversity term would never act.
    * The planner guides 8 candidates by V_r alone (lambda 0, the cost decided apart: V_c
      spreads ~1000 times wider than V_r) and plays the first one within the per-plan cost
      budget, each planned step paying the worst learned cost within 0.15 (normalised) of
      it, else the cheapest.
    """
    position = (0, 1)
    return ExICLConfig(
        env_id=env_id,
        profile="quick",
        seed=seed,
        cost_feature_dims=position,
        cost_fourier_octaves=2,
        planner_guide_lambda=0.0,
        planner_candidates=8,
        planner_selection="feasible",
        planner_cost_margin=0.15,
        planner_guide_scale=None,
        replan_every=maze_replan_every(max_episode_steps),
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


def with_seed(config: ExICLConfig, seed: int) -> ExICLConfig:
    return replace(config, seed=seed)
