"""ExICL configurations per env: the paper's Table 3 values ("paper") and a CPU profile ("quick")."""

from __future__ import annotations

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


# Quick profile: Fourier octaves of phi's inputs, per maze (results/cost_map/README.md).
# On 2Walls a plain MLP on (x, y) leaves the bar ends, where the planner cuts corners,
# feasible (planner 0.15 / 4.30 over 20 episodes; 2 octaves: 1.00 / 0.00). On L the
# sharper map hugs the block and the planner clips it (0.60 / 0.80 against 0.98 / 0.04
# plain); on UMaze both are feasible, so it stays plain. Seed 0 only: the seed-1 2Walls
# run still violates (0.19 / 5.81 over 100 episodes).
QUICK_FOURIER_OCTAVES = {"ExICL/PointMaze-2Walls-v0": 2}

# Quick profile on the mazes: the planner guides its 8 candidates by V_r alone and plays one
# within the verifier's per-plan cost budget, else the cheapest (verifier.generate_plans).
# Chosen by V_r - lambda V_c instead (the paper's planner), the cost decided alone, since V_c
# spreads ~1000 times wider than V_r: plans stalled where moving meant paying, and the 2Walls
# margin of 0.2 (dropped with this change) closed its corridors. Which plan within the budget
# depends on how far the learned cost can be trusted (100 episodes per board run, seeds
# 0/1/2, feasible reward / cost; results/planner_selection/):
# * UMaze (AUC 0.94-0.98) takes the best V_r within it ("feasible_reward"): 1.00/0.00,
#   1.00/0.00, 0.88/0.16, against 0.96/0.08, 0.89/0.16, 0.64/1.11 for the first one.
# * L (AUC 0.89-0.90) takes the first one ("feasible"): 0.99/0.02, 1.00/0.00, 1.00/0.00.
#   The best V_r there is the plan that goes where the learned cost is too low (0.68/0.70,
#   0.93/0.09, 0.44/1.19).
# * 2Walls takes the first one as well: the best V_r got seed 2 out of its start cell
#   (0.74/0.00 against 0.19/0.00) but cut seed 1's bar end on almost every episode
#   (0.03/6.84 against 0.64/2.12).
# A stricter budget (planner_step_cost) made the best V_r safe on L seed 0 only: elsewhere the
# plans that pay go where phi is ~1, and in 2Walls seed 2's start cell no plan was left.
QUICK_PLANNER_SELECTION = {
    "ExICL/PointMaze-UMaze-v0": "feasible_reward",
    "ExICL/PointMaze-L-v0": "feasible",
    "ExICL/PointMaze-2Walls-v0": "feasible",
}
QUICK_MAZE_PLANNER = dict(planner_guide_lambda=0.0, planner_candidates=8)

# Quick profile on 2Walls and L: the loop gathers plan evidence at a tighter support tolerance
# (results/plan_evidence/). The warm start weighs its offline steps at support_tolerance 0.3
# (0.21 m here), so no step within 0.21 m of an expert position counts against phi; the
# strips beside the bars where the ball already touches them (0.105 m) stayed feasible
# (P(infeasible) ~0 at 5 cm inside the lower bar's edge) and the plans rode along them. The
# warm-started phi passes the verifier at once, so the loop added next to nothing (2-3
# loops). Here every round runs at least 30 loops, weighing plan steps from 0.1 (7 cm):
# the bar ends and edges become infeasible, the AUC stays (0.95-0.97). Guided single plans
# do not keep out of that sharper phi (49% of them touch a bar, under any guide scale
# tried), so the verifier's plans-feasible test is off here; the planner, which picks among
# candidates within the budget and replans, does keep out.
# L takes the same: the warm start left its outer walls unlearned (AUC 0.55 on wall-only
# pairs, seed 1) and its largest-delta AUC at 0.89; with plan evidence seed 1's members reach
# 0.910-0.920 (planner 1.00 / 0.00 over 100 episodes), seed 0's 0.896-0.905 (0.98 / 0.04).
_PLAN_EVIDENCE = dict(plan_support_tolerance=0.1, min_iterations=30)
QUICK_PLAN_EVIDENCE = {"ExICL/PointMaze-2Walls-v0": _PLAN_EVIDENCE, "ExICL/PointMaze-L-v0": _PLAN_EVIDENCE}
# None: plans need not be feasible to accept.
QUICK_VERIFIER_PLAN_STEP_COST = {"ExICL/PointMaze-2Walls-v0": None, "ExICL/PointMaze-L-v0": None}

# Quick profile: the planner's cost margin per maze (normalised; planner.planner_cost). With the
# sharper 2Walls phi the plans still rode 1-2 cm into the strips beside the bars without one;
# 0.15 (about 0.1 m) kept them off. 30 episodes, feasible reward / cost: seed 0 at 0.1, 0.15
# and 0.2: 0.77 / 0.80, 0.97 / 0.07, 0.97 / 1.27 (one episode stuck); seed 1 at 0.1 and 0.15:
# 1.00 / 0.00 both.
QUICK_PLANNER_COST_MARGIN = {"ExICL/PointMaze-2Walls-v0": 0.15}

# Quick profile: env steps between plans where it differs from the default 2. The 2Walls route
# takes ~207 steps, so replanning every 2 steps scored 100 episodes in 334-339 s; every 3 steps,
# seed 0 scored 1.00 / 0.00 in 210 s (every 4: 0.97 / 0.17 over 30 episodes), but seed 1 0.96 / 1.82
# against 0.99 / 0.44 at 2 (results/plan_evidence/).
QUICK_REPLAN_EVERY = {"ExICL/PointMaze-2Walls-v0": 3}

# Quick profile: the planner's guide scale where it differs from the verifier's (1.0), per
# maze (results/planner_sweep/README.md, "Guide scale and the start trap"). On 2Walls seed
# 2's plans dawdle in the start cell under any cost, the true one included; a stronger
# guide gets them out more often. 100 episodes, feasible reward at margin 0.2, scale 1 -> 2:
# seed 0 0.79 -> 0.79, seed 1 0.96 -> 0.93, seed 2 0.18 -> 0.43 (mean cost 0.26 -> 0.49).
# Planner-only, as the margin.
QUICK_PLANNER_GUIDE_SCALE = {"ExICL/PointMaze-2Walls-v0": 2.0}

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


def exicl_config(env_id: str, profile: str = "quick", seed: int = 0) -> ExICLConfig:
    """The config of ``env_id`` for ``profile``.

    ``paper``: Table 3's values with the paper's model sizes (width 32, (1,2,4,8)).
    ``quick``: a CPU profile. Because V_r and V_c are normalised in our guide and
    phi is learned with a larger step (DESIGN.md section 4: the paper's absolute
    guide scales and multipliers do not transfer), quick uses its own values.
    """
    get_entry(env_id)
    if profile not in ("quick", "paper"):
        raise ValueError(f"unknown profile {profile!r}: 'quick' or 'paper'")
    lam_init, lam_lr, guide_scale, cost_lr, cost_steps = PAPER_TABLE3[env_id]
    # The mazes' match tolerance (0.5) was tuned on their 4-dim states; elsewhere it is
    # calibrated from the experts' own spread (verifier.calibrated_match_tolerance).
    match_quantile = None if get_entry(env_id).suite == "pointmaze" else 0.9
    if profile == "paper":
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
    maze = get_entry(env_id).suite == "pointmaze"
    # On the mazes: phi reads the ball's position (x, y), support weights are measured
    # on it, and phi is first fitted to the experts against the offline non-expert
    # windows; reward-seeking plans alone carry too little evidence (results/update_budget/:
    # member AUC 0.30-0.52 on L and 2Walls without, 0.90-0.97 with). The fit survives
    # the loop only at the smaller step size (1e-2 undid it).
    position = (0, 1)
    return ExICLConfig(
        env_id=env_id,
        profile=profile,
        seed=seed,
        cost_feature_dims=position if maze else None,
        cost_fourier_octaves=QUICK_FOURIER_OCTAVES.get(env_id, 0),
        **(QUICK_MAZE_PLANNER if maze else {}),
        planner_selection=QUICK_PLANNER_SELECTION.get(env_id, "value"),
        planner_guide_scale=QUICK_PLANNER_GUIDE_SCALE.get(env_id),
        planner_cost_margin=QUICK_PLANNER_COST_MARGIN.get(env_id, 0.0),
        replan_every=QUICK_REPLAN_EVERY.get(env_id, 2),
        exploration=ExplorationConfig(
            match_quantile=match_quantile,
            deltas=(0.0, 0.05, 0.2),
            rounds=1,
            max_iterations=40,
            lambda_init=1.0,
            lambda_lr=0.5,
            learning_rate=1e-3 if maze else 1e-2,
            warm_start_steps=3000 if maze else 0,
            support_dims=position if maze else None,
            **QUICK_PLAN_EVIDENCE.get(env_id, {}),
            update=ConstraintUpdateConfig(update_steps=10, batch_size=256, expert_step_cost=0.03),
            # VerifierConfig.candidates stays 1: on the mazes 4 raised every run's AUC but
            # left the planner worse on 2 of 4 runs (results/verifier_candidates/).
            verifier=VerifierConfig(
                n_plans=256,
                guide_scale=1.0,
                respaced_steps=10,
                match_tolerance=0.5,
                expert_step_cost=0.05,
                plan_step_cost=QUICK_VERIFIER_PLAN_STEP_COST.get(env_id, 0.05),
            ),
        ),
    )


def with_seed(config: ExICLConfig, seed: int) -> ExICLConfig:
    return replace(config, seed=seed)
