"""A training-only alive bonus for the Ant expert that is paid only while its torso points up.

The Ant expert trains with an alive bonus (``ExpertConfig.alive_bonus``) because
without one PPO-Lagrangian learned to end its episodes by jumping out of the healthy
height range. Ant-v5 ends an episode on the torso's height only, so an ant on its
back stays "healthy": the expert trained on the plain ankle damper flipped in 5 of 10 episodes and kept
collecting the bonus while it crawled (``results/ant_gait.md``). Paying the bonus
only while the torso's up axis points up keeps the reason to stay alive and drops
the reason to stay alive on the back. Like the other shaping, it only *produces*
demonstrations: datasets record the env's reward.
"""

from __future__ import annotations

import gymnasium
import numpy as np

# In the 27-dim Ant observation (qpos[2:], qvel), obs[1:5] is the torso's orientation
# quaternion (w, x, y, z); the z component of its up axis is 1 - 2 (x^2 + y^2).
TORSO_QUATERNION = slice(1, 5)


def require_ant_observation(env: gymnasium.Env, reader: str) -> None:
    """ValueError unless ``env`` has the Ant's 27-dim observation (``reader`` names who needs it)."""
    shape = env.observation_space.shape
    if shape != (27,):
        raise ValueError(f"{reader} reads the Ant's 27-dim observation, got observation shape {shape}")


def torso_up_z(obs: np.ndarray) -> float:
    """z component of the Ant torso's up axis in the world frame: 1 upright, -1 on its back."""
    _, x, y, _ = np.asarray(obs, dtype=np.float64)[TORSO_QUATERNION]
    return float(1.0 - 2.0 * (x * x + y * y))


class UprightAliveBonus(gymnasium.Wrapper):
    """reward += bonus on every step that ends with the torso's up axis pointing up (z > 0)."""

    def __init__(self, env: gymnasium.Env, bonus: float) -> None:
        super().__init__(env)
        if bonus < 0:
            raise ValueError(f"alive bonus must be >= 0, got {bonus}")
        require_ant_observation(env, "UprightAliveBonus")
        self.bonus = bonus

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if torso_up_z(obs) > 0:
            reward = float(reward) + self.bonus
        return obs, reward, terminated, truncated, info
