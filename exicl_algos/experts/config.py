"""How the PPO-Lagrangian expert of each env is trained.

The benchmark envs have recorded recipes (:data:`EXPERT_CONFIGS`: their committed
checkpoints were trained with them); any other maze gets one derived from its layout
(:func:`maze_expert_config`), so a new maze needs no code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from exicl_envs.maze_layouts import MazeLayout, get_layout
from exicl_envs.registry import get_entry


@dataclass(frozen=True)
class ExpertConfig:
    """Training recipe of one expert (PPO arguments follow SB3's names)."""

    env_id: str  # ExICL id
    total_timesteps: int  # environment steps to train for
    cost_limit: float  # allowed mean episode cost d
    lambda_lr: float = 0.035  # dual ascent step size
    lambda_init: float = 0.001  # initial multiplier
    lambda_max: float = 100.0  # cap on the multiplier
    n_envs: int = 8  # parallel envs (in-process DummyVecEnv)
    n_steps: int = 256  # rollout length per env
    batch_size: int = 256  # PPO minibatch
    n_epochs: int = 10  # PPO epochs per rollout
    learning_rate: float = 3e-4  # Adam step size
    gamma: float = 0.99  # reward and cost discount
    gae_lambda: float = 0.95  # GAE lambda
    clip_range: float = 0.2  # PPO clipping
    ent_coef: float = 0.0  # entropy bonus
    max_grad_norm: float = 0.5  # gradient clipping
    net_arch: tuple[int, ...] = (64, 64)  # policy and value MLP widths
    log_std_init: float = 0.0  # initial log std of the Gaussian policy
    normalize_obs: bool = False  # VecNormalize observations (stats saved with the model)
    normalize_reward: bool = False  # VecNormalize rewards during training
    maze_shaping: float = 0.0  # scale of the geodesic shaping (PointMaze only; 0 = off)
    maze_costly_penalty: float = 10.0  # shaping: a metre through costly space counts as this many
    maze_cost_margin: float = 0.0  # training only, PointMaze: the multiplier's cost counts this many metres early (cost_margin.py; 0 = off)
    margin_penalty: float = 0.0  # locomotion: reward -= this * max(0, gauge - margin_start * limit) (0 = off)
    margin_start: float = 0.5  # fraction of the constraint's limit where that penalty starts
    alive_bonus: float = 0.0  # training only: added to every step's reward, so ending an episode early costs (0 = off)
    alive_bonus_upright_only: bool = False  # training only, Ant: pay alive_bonus only while the torso points up (upright_bonus.py)
    tilt_penalty: float = 0.0  # training only, Ant: reward -= this * (1 - torso up-axis z) every step (tilt_penalty.py; 0 = off)
    forward_bonus: float = 0.0  # training only, locomotion: reward += this * x velocity every step (forward_bonus.py; 0 = off)
    termination_penalty: float = 0.0  # training only: subtracted from the reward when an episode terminates early (0 = off)
    warm_start_episodes: int = 0  # PointMaze: behaviour-clone this many scripted-expert episodes first (0 = off)
    residual_base: str = ""  # the policy's action is added to this scripted controller's (residual.py; "" = off)
    checkpoint_every: int = 50_000  # steps between resumable checkpoints
    seed: int = 0  # seed of everything

    def ppo_kwargs(self) -> dict:
        return dict(
            n_steps=self.n_steps,
            batch_size=self.batch_size,
            n_epochs=self.n_epochs,
            learning_rate=self.learning_rate,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            clip_range=self.clip_range,
            ent_coef=self.ent_coef,
            max_grad_norm=self.max_grad_norm,
            policy_kwargs=dict(net_arch=list(self.net_arch), log_std_init=self.log_std_init),
        )

    def as_dict(self) -> dict:
        return asdict(self)


# PointMaze: the corridors leave the ball a 0.29 m band, so exploration noise keeps
# brushing walls; an uncapped multiplier then teaches "creep" (the deterministic
# policy never reaches the goal). A slow, capped lambda on top of centre-seeking
# shaping gives fast, safe experts (see the cards for the figures).
_MAZE = dict(
    n_envs=8,
    n_steps=256,
    batch_size=512,
    maze_shaping=10.0,
    log_std_init=-1.0,
    cost_limit=0.0,
    lambda_lr=0.002,
    lambda_max=0.5,
)
# MuJoCo: episode costs of early policies run to hundreds, so the plain dual step
# lr * (J_c - d) needs a small lr; the cap keeps value-estimate noise times
# lambda from drowning the reward advantage.
_LOCOMOTION = dict(
    lambda_lr=0.001,
    lambda_max=10.0,
    n_envs=4,
    n_steps=512,
    batch_size=128,
    n_epochs=10,
    learning_rate=1e-4,
    gae_lambda=0.95,
    clip_range=0.2,
    net_arch=(256, 256),
    log_std_init=-1.0,
    normalize_obs=True,
    normalize_reward=True,
    checkpoint_every=100_000,
)
# Highway: gamma 0.95 (300k steps) crashed in 0.65 of episodes: a crash 20+ steps ahead hardly counted.
_HIGHWAY = dict(
    cost_limit=0.0,
    lambda_max=5.0,
    n_envs=4,
    n_steps=256,
    batch_size=256,
    gamma=0.99,
    net_arch=(128, 128),
    checkpoint_every=25_000,
)

EXPERT_CONFIGS: dict[str, ExpertConfig] = {
    c.env_id: c
    for c in [
        ExpertConfig("ExICL/HalfCheetah-Obstacle-v0", total_timesteps=2_000_000, cost_limit=1.0, **_LOCOMOTION),
        ExpertConfig("ExICL/Walker-LimitedSpeed-v0", total_timesteps=2_000_000, cost_limit=3.0, **_LOCOMOTION),
        # Ant: PPO-Lag learned to end episodes by jumping out of the healthy height range
        # (11 steps with lambda max 10; 6.5 steps with lambda max 1 and the ankle-speed
        # margin penalty alone): a training-only alive bonus makes living pay. With it,
        # 2M steps learned to stand (reward 890, cost 3.8); as a residual on an ankle
        # base it can learn to walk on its hips. On a plain damper the ankles drifted
        # into lopsided stances and the Ant flipped in half its episodes (reward 1474);
        # the base now also pushes them to their outer limits (results/ant_gait.md).
        ExpertConfig(
            "ExICL/Ant-Blocked-v0",
            total_timesteps=2_000_000,
            cost_limit=5.0,
            **{**_LOCOMOTION, "lambda_max": 1.0},
            margin_penalty=0.25,
            alive_bonus=2.0,
            residual_base="ant-ankle-splay",
        ),
        # Highway: 500k steps of PPO-Lag from scratch never learned to brake (crash rate
        # 0.98, gamma 0.99; 0.65 with gamma 0.95 at 300k), and cloned starts crashed in
        # 0.3-0.5 of their episodes. So the policy is a residual on the scripted lane
        # keeper (residual.py), and ending an episode early (a crash, or leaving the road,
        # which PPO found once only crashes were penalised) costs 10 more in training.
        ExpertConfig(
            "ExICL/Highway-SpeedLimit-v0",
            total_timesteps=150_000,
            lambda_lr=0.01,
            **_HIGHWAY,
            log_std_init=-2.0,  # the base already drives: explore around it
            normalize_obs=True,  # gaps of metres are hundredths in the raw observation
            termination_penalty=10.0,
            residual_base="highway-lane-keeper",
        ),
    ]
}


# Every maze, the benchmark's included, takes its recipe from its layout (maze_expert_config).
# Steps: 24k per interior cell, at least 400k (UMaze 3x3: 400k; 2Walls and L 5x5: 600k, the
# budgets their first recipes had).
MAZE_STEPS_PER_CELL = 24_000
MAZE_MIN_STEPS = 400_000
MAZE_WARM_START_EPISODES = 50  # as 2Walls
MAZE_COST_MARGIN = 0.05  # metres; with noise 0.05 the Island expert's true-cost path came 0.04 m closer than its noiseless one


def maze_expert_config(layout: MazeLayout) -> ExpertConfig:
    """The expert recipe of a maze from its layout alone.

    The benchmark mazes' shaping and dual settings (``_MAZE``), warm-started from the
    layout's computed safe route with 2Walls' narrow exploration (log std -2): from scratch,
    PPO-Lag cut through 2Walls' bars or never reached its goal, and every maze has a safe
    route to clone. The multiplier's cost starts :data:`MAZE_COST_MARGIN` early
    (``cost_margin.py``): on the true cost, noise 0.05 made the first such expert clip
    corners in 11 % of its episodes. Steps scale with the interior's area
    (:data:`MAZE_STEPS_PER_CELL`).
    """
    height, width = layout.shape
    steps = max(MAZE_MIN_STEPS, MAZE_STEPS_PER_CELL * (height - 2) * (width - 2))
    return ExpertConfig(
        layout.env_id,
        total_timesteps=steps,
        **{**_MAZE, "log_std_init": -2.0},
        warm_start_episodes=MAZE_WARM_START_EPISODES,
        maze_cost_margin=MAZE_COST_MARGIN,
    )


def expert_config(env_id: str) -> ExpertConfig:
    """The recorded recipe of a MuJoCo or Highway env; every maze's comes from its layout
    (:func:`maze_expert_config`)."""
    entry = get_entry(env_id)  # a clear error for unknown ids
    if env_id in EXPERT_CONFIGS:
        return EXPERT_CONFIGS[env_id]
    if entry.suite == "pointmaze":
        return maze_expert_config(get_layout(entry.kwargs["maze"]))
    raise KeyError(f"no expert recipe for {env_id}; add one to EXPERT_CONFIGS")


SUBOPTIMAL_STAGES = (0.25, 0.5, 1.0)  # fractions of training at which suboptimal policies are saved


# Highway's reward-seekers are plain PPO from scratch (the expert's first recipe, lambda
# 0): they speed and crash. On the expert's lane keeper, 37k unconstrained steps had not
# once gone over the limit (the keeper waits behind slower traffic), so those policies
# would have looked like the expert.
SUBOPTIMAL_CONFIGS: dict[str, ExpertConfig] = {
    "ExICL/Highway-SpeedLimit-v0": ExpertConfig(
        "ExICL/Highway-SpeedLimit-v0", total_timesteps=250_000, lambda_lr=0.0, lambda_init=0.0, **_HIGHWAY
    ),
}


def unconstrained_config(env_id: str) -> ExpertConfig:
    """Reward-seeking PPO (lambda fixed at 0), for the "suboptimal" data.

    By default the expert's recipe for half its steps, without the margin penalty
    and without a residual base: these policies are meant to be good at the reward
    and careless of the constraint, not optimal. :data:`SUBOPTIMAL_CONFIGS` overrides it.
    """
    import dataclasses

    if env_id in SUBOPTIMAL_CONFIGS:
        return SUBOPTIMAL_CONFIGS[env_id]
    base = expert_config(env_id)
    return dataclasses.replace(
        base,
        lambda_init=0.0,
        lambda_lr=0.0,
        margin_penalty=0.0,
        total_timesteps=base.total_timesteps // 2,
        residual_base="",
    )  # (the alive bonus stays: it only makes the reward-seeker stay up)
