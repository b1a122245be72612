"""A training-only end to an episode once the Ant's torso is upside down.

Ant-v5 ends an episode only when the torso's height leaves [0.2, 1.0]. An Ant on
its back stays "healthy" and keeps collecting the healthy reward while it
crawls: half of the first residual expert's evaluation episodes flipped and
then moved at 0.2-1.3 m/s, against ~2 m/s upright. Ending the training episode
at the flip makes it lose the rest of its healthy (and alive) reward, which
PPO's value function sees. Used only to *produce* demonstrations: datasets and
evaluation use the env as registered.
"""

from __future__ import annotations

import gymnasium
import mujoco
import numpy as np


def torso_up(quaternion: np.ndarray) -> float:
    """z component of the torso's up axis for a (w, x, y, z) unit quaternion: 1 upright, -1 on its back."""
    _, x, y, _ = quaternion
    return float(1.0 - 2.0 * (x * x + y * y))


class FlipTermination(gymnasium.Wrapper):
    """terminated = True on the step where the torso's up axis points below the horizon."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        model = getattr(env.unwrapped, "model", None)
        if not isinstance(model, mujoco.MjModel) or model.njnt == 0 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"{env.spec.id if env.spec else env}: flip termination needs a MuJoCo body with a free joint")

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if torso_up(self.env.unwrapped.data.qpos[3:7]) < 0.0:  # the free joint's orientation
            terminated = True
        return obs, reward, terminated, truncated, info
