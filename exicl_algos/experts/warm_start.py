"""Warm start for experts: behaviour-clone a scripted driver into the PPO-Lagrangian
policy before training.

On 2Walls, PPO-Lag from scratch either cuts through the walls (a low lambda cap:
the shortcut saves most of the route) or, with a higher cap, learns to avoid all
risk and never reaches the goal (``datasets/experts`` notes). On Highway it never
learned to brake or change lanes: 500k steps gave a policy that crashed in 98% of
its episodes. Starting from a policy that already drives safely removes the
exploration problem; PPO-Lag then only has to keep it safe and make it better.
The clone is fitted to the controller's clean actions on states visited with
exploration noise (so it also knows how to get back on track).
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch

from tqdm import tqdm

from exicl_envs.registry import get_entry
from exicl_envs.scripted import LaneKeepingController, WaypointController


HIGHWAY_WARM_START_SPEED = 35.0  # m/s: cruise speed of the scripted highway driver, a margin under the limit


def scripted_expert(env_id: str):
    """The scripted safe policy of ``env_id`` that a warm start clones."""
    entry = get_entry(env_id)
    if entry.suite == "pointmaze":
        return WaypointController.safe_route(entry.kwargs["maze"])
    if entry.suite == "highway":
        # Lane keeping only: the overtaking decisions hang on the controller's memory of
        # the lane it is heading for, which an MLP clone of obs -> action cannot see
        # (cloned with lane changes, the policy crashed in 0.4 of its episodes).
        return LaneKeepingController(target_speed=HIGHWAY_WARM_START_SPEED, lane_changes=False)
    raise ValueError(f"{env_id}: no scripted expert to warm-start from (PointMaze and Highway have one); set warm_start_episodes=0")


def scripted_pairs(
    env_id: str, episodes: int, noise: float, seed: int, driver=None
) -> tuple[np.ndarray, np.ndarray]:
    """(observations, clean controller actions) from noisy rollouts of ``env_id``'s scripted expert.

    With ``driver`` (obs -> action, e.g. the clone so far), the driver's noisy actions
    are played and the controller only labels the states it visits (DAgger).
    """
    env = gymnasium.make(env_id)
    controller = scripted_expert(env_id)
    rng = np.random.default_rng(seed)
    observations, actions = [], []
    for k in tqdm(range(episodes), desc=f"warm start {env_id}", unit="episode"):
        controller.reset()
        obs, _ = env.reset(seed=seed + k)
        while True:
            action = np.asarray(controller(obs), dtype=np.float64)
            observations.append(obs)
            actions.append(action)
            played = action if driver is None else np.asarray(driver(obs), dtype=np.float64)
            executed = np.clip(played + rng.normal(0.0, noise, action.shape), -1.0, 1.0)
            obs, _, terminated, truncated, _ = env.step(executed.astype(np.float32))
            if terminated or truncated:
                break
    env.close()
    return np.array(observations), np.array(actions)


def clone_into_policy(policy, observations: np.ndarray, actions: np.ndarray, steps: int = 3000, seed: int = 0) -> float:
    """Fit the SB3 policy's mean action to ``actions`` by MSE (Adam); returns the last loss."""
    obs = torch.as_tensor(observations, dtype=torch.float32)
    target = torch.as_tensor(actions, dtype=torch.float32)
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(seed)
    loss = torch.tensor(0.0)
    for _ in range(steps):
        idx = torch.randint(0, len(obs), (256,), generator=generator)
        features = policy.extract_features(obs[idx], policy.pi_features_extractor)
        mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        loss = ((mean - target[idx]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return loss.item()


WARM_START_NOISE = 0.2  # action noise of the warm start's rollouts


def warm_start(model, env_id: str, episodes: int, dagger_rounds: int, seed: int) -> str:
    """Clone ``env_id``'s scripted expert into ``model.policy`` (an SB3 model); returns a summary.

    First on ``episodes`` noisy controller rollouts; then ``dagger_rounds`` times on
    the states the clone itself visits (``episodes // 3`` more each round), labelled
    by the controller, so it also learns to recover from its own drift. When the
    model trains on normalised observations (VecNormalize), the normaliser starts
    from the clone data's statistics and the clone is fitted in those units.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    venv = model.get_env()
    normalised = isinstance(venv, VecNormalize) and venv.norm_obs
    obs, actions = scripted_pairs(env_id, episodes, WARM_START_NOISE, seed)
    if normalised:
        venv.obs_rms.mean, venv.obs_rms.var, venv.obs_rms.count = obs.mean(0), obs.var(0), float(len(obs))

    def inputs(o: np.ndarray) -> np.ndarray:
        return venv.normalize_obs(o) if normalised else o

    loss = clone_into_policy(model.policy, inputs(obs), actions, seed=seed)
    for r in range(1, dagger_rounds + 1):
        more_obs, more_actions = scripted_pairs(
            env_id,
            max(episodes // 3, 1),
            WARM_START_NOISE,
            seed + 1000 * r,
            driver=lambda o: model.predict(inputs(o), deterministic=True)[0],
        )
        obs, actions = np.concatenate([obs, more_obs]), np.concatenate([actions, more_actions])
        loss = clone_into_policy(model.policy, inputs(obs), actions, seed=seed + r)
    return f"warm start cloned {len(obs)} scripted pairs ({dagger_rounds} DAgger rounds, MSE {loss:.4f})"
