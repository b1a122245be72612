"""Train (or resume training) the PPO-Lagrangian expert of one env, with checkpoints."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import gymnasium
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize
from tqdm import tqdm

import exicl_envs  # noqa: F401  (registers the ids)
from exicl_algos.atomic import write_json
from exicl_algos.experts.config import ExpertConfig
from exicl_algos.experts.cost_margin import MazeCostMargin
from exicl_algos.experts.forward_bonus import ForwardBonus
from exicl_algos.experts.margin_penalty import MarginPenalty
from exicl_algos.experts.policy import MODEL_FILE, NORMALIZER_FILE
from exicl_algos.experts.residual import ResidualAction, write_policy_meta
from exicl_algos.experts.shaping import GeodesicShaping
from exicl_algos.experts.termination_penalty import TerminationPenalty
from exicl_algos.experts.tilt_penalty import TiltPenalty
from exicl_algos.experts.upright_bonus import UprightAliveBonus
from exicl_algos.ppo_lagrangian import PPOLagrangian

CHECKPOINT_FILE = "checkpoint.zip"
CHECKPOINT_NORMALIZER = "checkpoint_vecnormalize.pkl"
PROGRESS_FILE = "training.json"


def make_training_env(config: ExpertConfig, wrap=None) -> VecEnv:
    """The vectorised training env; ``wrap`` (env -> env) is applied first (e.g. a different cost)."""

    def factory():
        env = gymnasium.make(config.env_id)
        if wrap is not None:
            env = wrap(env)
        if config.residual_base:
            env = ResidualAction(env, config.residual_base)
        if config.alive_bonus and config.alive_bonus_upright_only:
            env = UprightAliveBonus(env, bonus=config.alive_bonus)
        elif config.alive_bonus:
            env = gymnasium.wrappers.TransformReward(env, lambda reward: reward + config.alive_bonus)
        if config.tilt_penalty:
            env = TiltPenalty(env, weight=config.tilt_penalty)
        if config.forward_bonus:
            env = ForwardBonus(env, weight=config.forward_bonus)
        if config.termination_penalty:
            env = TerminationPenalty(env, penalty=config.termination_penalty)
        if config.margin_penalty:
            env = MarginPenalty(env, scale=config.margin_penalty, start=config.margin_start)
        if config.maze_shaping:
            env = GeodesicShaping(env, scale=config.maze_shaping, costly_penalty=config.maze_costly_penalty)
        if config.maze_cost_margin:
            env = MazeCostMargin(env, margin=config.maze_cost_margin)
        return Monitor(env)

    venv = DummyVecEnv([factory] * config.n_envs)
    venv.seed(config.seed)
    if config.normalize_obs or config.normalize_reward:
        venv = VecNormalize(venv, norm_obs=config.normalize_obs, norm_reward=config.normalize_reward, gamma=config.gamma)
    return venv


def _save_atomically(model: PPOLagrangian, venv: VecEnv, directory: Path, model_name: str, norm_name: str) -> None:
    tmp = directory / f".{model_name}.tmp.zip"
    model.save(tmp)
    os.replace(tmp, directory / model_name)
    if isinstance(venv, VecNormalize):
        tmp_norm = directory / f".{norm_name}.tmp"
        venv.save(tmp_norm)
        os.replace(tmp_norm, directory / norm_name)


class _Checkpointer(BaseCallback):
    """Progress bar, periodic resumable checkpoints, and the training record."""

    def __init__(
        self, config: ExpertConfig, directory: Path, record: dict, show_progress: bool, stages: tuple[float, ...]
    ) -> None:
        super().__init__()
        self.config, self.directory, self.record = config, directory, record
        self.show_progress = show_progress
        self.stage_steps = [int(f * config.total_timesteps) for f in stages]
        self._last_save = 0
        self._started = time.time()
        self._wall_before = record.get("wall_clock_s", 0.0)

    def _on_training_start(self) -> None:
        self._last_save = self.model.num_timesteps
        self.bar = tqdm(
            total=self.config.total_timesteps,
            initial=self.model.num_timesteps,
            desc=f"train {self.config.env_id}",
            unit="step",
            disable=not self.show_progress,
        )

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        if self.model.num_timesteps - self._last_save >= self.config.checkpoint_every:
            self.save(CHECKPOINT_FILE, CHECKPOINT_NORMALIZER, finished=False)
        for k, at in enumerate(self.stage_steps):
            stage_dir = self.directory / f"stage_{k}"
            if self.model.num_timesteps >= at and not (stage_dir / MODEL_FILE).is_file():
                stage_dir.mkdir(exist_ok=True)
                _save_atomically(self.model, self.training_env, stage_dir, MODEL_FILE, NORMALIZER_FILE)
                write_policy_meta(stage_dir, self.config.residual_base)
        return True

    def _on_rollout_end(self) -> None:
        costs = list(self.model.episode_cost_history)[-20:]
        rewards = [info["r"] for info in self.model.ep_info_buffer][-20:]  # the training reward (with any shaping)
        self.bar.set_postfix(
            lam=f"{self.model.lagrange_multiplier:.2f}",
            ep_cost=f"{sum(costs) / max(len(costs), 1):.2f}",
            ep_rew=f"{sum(rewards) / max(len(rewards), 1):.1f}",
        )

    def save(self, model_name: str, norm_name: str, finished: bool) -> None:
        self._last_save = self.model.num_timesteps
        _save_atomically(self.model, self.training_env, self.directory, model_name, norm_name)
        write_policy_meta(self.directory, self.config.residual_base)
        self.record.update(
            timesteps=int(self.model.num_timesteps),
            wall_clock_s=round(self._wall_before + time.time() - self._started, 1),
            lagrange_multiplier=float(self.model.lagrange_multiplier),
            finished=finished,
        )
        write_json(self.directory / PROGRESS_FILE, self.record)

    def _on_training_end(self) -> None:
        self.bar.close()


def _same_config(recorded: dict, config: ExpertConfig) -> bool:
    """Does a recorded (JSON) config describe ``config``? Fields added to the
    dataclass after the run was recorded count as their defaults."""
    current = json.loads(json.dumps(config.as_dict()))  # tuples come back as lists
    defaults = json.loads(json.dumps(ExpertConfig(env_id="", total_timesteps=0, cost_limit=0.0).as_dict()))
    return all(recorded.get(k, defaults[k]) == v for k, v in current.items()) and set(recorded) <= set(current)


def train_expert(
    config: ExpertConfig,
    directory: Path,
    command: str = "",
    show_progress: bool = True,
    stages: tuple[float, ...] = (),
) -> Path:
    """Train ``config``'s expert into ``directory``; resume from its checkpoint if one is there.

    Writes ``model.zip`` (+ ``vecnormalize.pkl``) and ``training.json`` when done;
    ``checkpoint.zip`` every ``config.checkpoint_every`` steps until then; and a
    copy of the policy in ``stage_<k>/`` when training passes each fraction in
    ``stages`` (the "suboptimal" data sources).
    """
    directory.mkdir(parents=True, exist_ok=True)
    venv = make_training_env(config)
    record = {"config": config.as_dict(), "command": command, "timesteps": 0, "wall_clock_s": 0.0}
    checkpoint = directory / CHECKPOINT_FILE
    if (directory / PROGRESS_FILE).is_file():
        previous = json.loads((directory / PROGRESS_FILE).read_text())
        if not _same_config(previous.get("config", {}), config):
            raise ValueError(
                f"{directory} holds a run with a different config; move it away or pass another --out"
            )
        if previous.get("finished"):
            print(f"{config.env_id}: already trained ({previous['timesteps']} steps) in {directory}")
            return directory
        record.update(previous)
    if checkpoint.is_file():
        if isinstance(venv, VecNormalize):
            venv = VecNormalize.load(str(directory / CHECKPOINT_NORMALIZER), venv.venv)
        model = PPOLagrangian.load(checkpoint, env=venv, device="cpu")
        model._last_obs = None  # the saved observation belongs to the old process: reset the envs
        print(f"{config.env_id}: resuming from {model.num_timesteps} steps")
    else:
        model = PPOLagrangian(
            "MlpPolicy",
            venv,
            cost_limit=config.cost_limit,
            lambda_init=config.lambda_init,
            lambda_lr=config.lambda_lr,
            lambda_max=config.lambda_max,
            seed=config.seed,
            device="cpu",
            verbose=0,
            **config.ppo_kwargs(),
        )
        if config.warm_start_episodes:
            from exicl_algos.experts.warm_start import WARM_START_NOISE, clone_into_policy, scripted_pairs

            obs, actions = scripted_pairs(config.env_id, config.warm_start_episodes, WARM_START_NOISE, config.seed)
            loss = clone_into_policy(model.policy, obs, actions, seed=config.seed)
            print(f"{config.env_id}: warm start cloned {len(obs)} scripted pairs (MSE {loss:.4f})")
    saver = _Checkpointer(config, directory, record, show_progress, stages)
    remaining = config.total_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=saver, reset_num_timesteps=False)
    else:
        saver.init_callback(model)
    saver.save(MODEL_FILE, NORMALIZER_FILE, finished=True)
    for leftover in (checkpoint, directory / CHECKPOINT_NORMALIZER):
        leftover.unlink(missing_ok=True)
    return directory
