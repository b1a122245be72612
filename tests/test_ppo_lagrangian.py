"""PPO-Lagrangian on a tiny CMDP whose unconstrained optimum violates the constraint."""

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from exicl_algos.ppo_lagrangian import PPOLagrangian

HORIZON = 10
COST_LIMIT = 2.0


class PushYourLuck(gymnasium.Env):
    """Reward = action in [-1, 1]; the next state holds the action; cost 1 when it is > 0.

    Unconstrained, the best policy always plays +1 and pays HORIZON per episode.
    """

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {"cost": 0.0}

    def step(self, action):
        a = float(np.clip(action[0], -1, 1))
        self.t += 1
        obs = np.array([a, self.t / HORIZON], np.float32)
        return obs, a, False, self.t >= HORIZON, {"cost": float(a > 0.0)}


class LambdaTrace(BaseCallback):
    def __init__(self):
        super().__init__()
        self.values = []

    def _on_rollout_end(self):
        self.values.append(self.model.lagrange_multiplier)

    def _on_step(self):
        return True


def deterministic_episode_cost(model, episodes=5):
    env = PushYourLuck()
    costs = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            total += info["cost"]
            done = terminated or truncated
        costs.append(total)
    return float(np.mean(costs))


KWARGS = dict(n_steps=200, batch_size=50, n_epochs=5, learning_rate=3e-3, gamma=0.9, seed=0, device="cpu")
STEPS = 12_000


@pytest.fixture(scope="module")
def trained():
    lagrangian = PPOLagrangian("MlpPolicy", PushYourLuck(), cost_limit=COST_LIMIT, lambda_lr=0.05, **KWARGS)
    trace = LambdaTrace()
    lagrangian.learn(STEPS, callback=trace)
    plain = PPO("MlpPolicy", PushYourLuck(), **KWARGS).learn(STEPS)
    return lagrangian, trace.values, plain


def test_unconstrained_ppo_violates(trained):
    _, _, plain = trained
    assert deterministic_episode_cost(plain) > COST_LIMIT + 3


def test_lambda_rises_and_the_policy_ends_under_the_limit(trained):
    lagrangian, lambdas, _ = trained
    assert max(lambdas) > 0.5 > lambdas[0]
    assert deterministic_episode_cost(lagrangian) <= COST_LIMIT
    assert np.mean(list(lagrangian.episode_cost_history)[-20:]) < HORIZON / 2


def test_save_and_load_keep_the_cost_critic_and_lambda(trained, tmp_path):
    lagrangian, _, _ = trained
    lagrangian.save(tmp_path / "model.zip")
    loaded = PPOLagrangian.load(tmp_path / "model.zip", device="cpu")
    assert loaded.lagrange_multiplier == lagrangian.lagrange_multiplier
    obs = np.random.default_rng(0).uniform(-1, 1, (8, 2)).astype(np.float32)
    np.testing.assert_allclose(
        loaded.cost_value(obs).detach().numpy(), lagrangian.cost_value(obs).detach().numpy()
    )


def test_missing_cost_is_a_clear_error():
    class NoCost(PushYourLuck):
        def step(self, action):
            obs, r, te, tr, _ = super().step(action)
            return obs, r, te, tr, {}

    model = PPOLagrangian("MlpPolicy", NoCost(), n_steps=16, batch_size=16, device="cpu")
    with pytest.raises(KeyError, match="info\\['cost'\\]"):
        model.learn(16)
