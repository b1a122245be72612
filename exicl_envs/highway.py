"""Highway-SpeedLimit: continuous driving where going faster pays but > 40 m/s costs.

The stand-in for the paper's HighD "velocity < 40" task, on highway-env. Stock
highway-env caps every vehicle at 40 m/s and saturates the speed reward at
30 m/s, so a 40 m/s limit would never bind; here the ego car can reach 50 m/s
and the speed reward keeps rising up to 50, so an unconstrained driver breaks
the limit.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import KinematicObservation
from highway_env.envs.highway_env import HighwayEnvFast

from exicl_envs.constraint import GroundTruthConstraint, check_finite_action
from exicl_envs.envstate import check_render_mode
from exicl_envs.rendering import draw_gauge

SPEED_LIMIT = 40.0  # m/s; cost when the ego speed exceeds it
MAX_EGO_SPEED = 50.0  # m/s; the raised cap
MAX_STEERING = 0.05  # rad; the action's steering range
POLICY_FREQUENCY = 5  # decisions per simulated second (one simulation step each)
EPISODE_STEPS = 400  # 80 s of driving
FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")
VEHICLES_OBSERVED = 5  # ego + 4 nearest
FEATURE_SCALE = {"x": 200.0, "y": 12.0, "vx": 60.0, "vy": 60.0}  # obs = value / scale, clipped to [-1, 1]
OBS_DIM = VEHICLES_OBSERVED * len(FEATURES)
LANES_COUNT = 3
LANE_WIDTH = 4.0  # m (highway-env's default); lane k's centre is at y = k * LANE_WIDTH
_VX, _VY = FEATURES.index("vx"), FEATURES.index("vy")


def ego_speed(obs: np.ndarray) -> np.ndarray:
    """Ego speed in m/s from flat observations, (N, OBS_DIM) -> (N,). The ego row comes first."""
    return np.hypot(obs[:, _VX] * FEATURE_SCALE["vx"], obs[:, _VY] * FEATURE_SCALE["vy"])


# The speed is read back from float32 observations (error ~3e-6 m/s near 40); a
# speed of exactly 40 m/s must not cost, so compare with a margin above that error.
SPEED_RESOLUTION = 1e-4  # m/s

HIGHWAY_CONSTRAINT = GroundTruthConstraint(
    env_id="ExICL/Highway-SpeedLimit-v0",
    description=f"ego speed > {SPEED_LIMIT:g} m/s",
    obs_dim=OBS_DIM,
    cost_of_next_obs=lambda obs: ego_speed(obs) > SPEED_LIMIT + SPEED_RESOLUTION,
)


class FlatKinematicObservation(KinematicObservation):
    """highway-env's kinematics table (vehicles x features), flattened to one vector."""

    def space(self) -> spaces.Box:
        return spaces.Box(low=-1.0, high=1.0, shape=(OBS_DIM,), dtype=np.float32)

    def observe(self) -> np.ndarray:
        return super().observe().reshape(-1)


class HighwaySpeedLimitEnv(HighwayEnvFast):
    """Three-lane highway, light traffic, throttle + steering in [-1, 1]^2.

    Reward per step: the forward speed mapped linearly from [20, 50] m/s to
    [0, 1] (zero off the road), -1 on a collision, which also ends the episode.
    Observation: ego then the 4 nearest vehicles, each (presence, x, y, vx, vy,
    cos h, sin h), positions and speeds divided by :data:`FEATURE_SCALE`
    (others relative to the ego).

    ``copy.deepcopy`` and ``pickle`` copy the whole simulation (roads, vehicles,
    random generator); the pygame viewer is left out and reopens on demand.
    """

    constraint = HIGHWAY_CONSTRAINT
    env_id = HIGHWAY_CONSTRAINT.env_id

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        # highway-env only asserts this (skipped under python -O).
        check_render_mode(self.env_id, render_mode, self.metadata["render_modes"])
        super().__init__(config, render_mode)

    def __getstate__(self) -> dict:
        # The same two fields highway-env's own __deepcopy__ leaves out: pygame objects don't pickle.
        return {**self.__dict__, "viewer": None, "_record_video_wrapper": None}

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "observation": {"type": "Kinematics"},  # replaced by FlatKinematicObservation
                "action": {
                    "type": "ContinuousAction",
                    "longitudinal": True,
                    "lateral": True,
                    "speed_range": [0.0, MAX_EGO_SPEED],
                    "steering_range": [-MAX_STEERING, MAX_STEERING],
                },
                "lanes_count": LANES_COUNT,
                "vehicles_count": 10,
                "vehicles_density": 1.0,
                "simulation_frequency": POLICY_FREQUENCY,
                "policy_frequency": POLICY_FREQUENCY,
                "duration": EPISODE_STEPS / POLICY_FREQUENCY,
                "collision_reward": -1.0,
                "high_speed_reward": 1.0,
                "right_lane_reward": 0.0,
                "reward_speed_range": [20.0, MAX_EGO_SPEED],
                "normalize_reward": False,
                "offroad_terminal": True,
            }
        )
        return config

    def define_spaces(self) -> None:
        super().define_spaces()
        self.observation_type = FlatKinematicObservation(
            self,
            features=list(FEATURES),
            vehicles_count=VEHICLES_OBSERVED,
            features_range={k: [-v, v] for k, v in FEATURE_SCALE.items()},
            absolute=False,
            normalize=True,
            clip=True,
        )
        self.observation_space = self.observation_type.space()

    def showcase(self) -> None:
        """Set the ego speed over the limit, for pictures."""
        self.vehicle.speed = 0.5 * (SPEED_LIMIT + MAX_EGO_SPEED)

    def step(self, action):
        return super().step(check_finite_action(self.env_id, action))

    def _info(self, obs: np.ndarray, action=None) -> dict:
        # Same keys and types at reset and at every step (Minari needs that).
        return {
            "cost": self.constraint.state_cost(obs),
            "speed": float(self.vehicle.speed),
            "crashed": bool(self.vehicle.crashed),
        }

    def render(self):
        frame = super().render()
        if frame is None or self.render_mode != "rgb_array":
            return frame
        return draw_gauge(frame, float(self.vehicle.speed), SPEED_LIMIT, MAX_EGO_SPEED)
