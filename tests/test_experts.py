"""Expert training plumbing: resumable checkpoints, stage snapshots, evaluation, cards."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from exicl_algos.cli import app
from exicl_algos.evaluation import evaluate_policy
from exicl_algos.experts.card import write_card
from exicl_algos.experts.config import expert_config, unconstrained_config
from exicl_algos.experts.policy import ExpertPolicy
from exicl_algos.experts.shaping import GeodesicShaping
from exicl_algos.experts.train import CHECKPOINT_FILE, PROGRESS_FILE, train_expert
from exicl_envs.scripted import WaypointController

ENV_ID = "ExICL/PointMaze-UMaze-v0"


def tiny_config(steps):
    return dataclasses.replace(
        expert_config(ENV_ID), total_timesteps=steps, n_envs=2, n_steps=64, batch_size=64, n_epochs=1, checkpoint_every=128
    )


def test_training_resumes_from_its_checkpoint(tmp_path):
    directory = tmp_path / "expert"
    train_expert(tiny_config(256), directory, show_progress=False)
    first = json.loads((directory / PROGRESS_FILE).read_text())
    assert first["finished"] and first["timesteps"] >= 256
    assert not (directory / CHECKPOINT_FILE).exists()  # promoted to model.zip
    # A longer budget in a new directory, interrupted half way, then resumed.
    resumed = tmp_path / "resumed"
    train_expert(tiny_config(256), resumed, show_progress=False)
    record = json.loads((resumed / PROGRESS_FILE).read_text())
    record.update(finished=False, config=tiny_config(512).as_dict())
    (resumed / PROGRESS_FILE).write_text(json.dumps(record))
    (resumed / "model.zip").rename(resumed / CHECKPOINT_FILE)
    train_expert(tiny_config(512), resumed, show_progress=False)
    after = json.loads((resumed / PROGRESS_FILE).read_text())
    assert after["finished"] and after["timesteps"] >= 512
    assert after["wall_clock_s"] >= record["wall_clock_s"]
    with pytest.raises(ValueError, match="different config"):
        train_expert(tiny_config(1024), directory, show_progress=False)


def test_unconstrained_training_saves_stage_policies(tmp_path):
    config = dataclasses.replace(
        unconstrained_config(ENV_ID), total_timesteps=256, n_envs=2, n_steps=64, batch_size=64, n_epochs=1
    )
    assert config.lambda_lr == 0.0 and config.lambda_init == 0.0
    train_expert(config, tmp_path, show_progress=False, stages=(0.5, 1.0))
    policies = [ExpertPolicy(tmp_path / f"stage_{k}") for k in range(2)]
    obs = np.zeros(4)
    assert all(p(obs).shape == (2,) for p in policies)


def test_evaluation_and_card(tmp_path):
    train_expert(tiny_config(128), tmp_path, show_progress=False)
    result = evaluate_policy(ENV_ID, ExpertPolicy(tmp_path), episodes=3, seed=5)
    assert result["episodes"] == 3 and 0.0 <= result["violation_rate"] <= 1.0
    again = evaluate_policy(ENV_ID, ExpertPolicy(tmp_path), episodes=3, seed=5)
    assert again == result  # same seed, same numbers
    result["command"] = "test"
    (tmp_path / "evaluation.json").write_text(json.dumps(result))
    card = write_card(tmp_path).read_text()
    assert "PPO-Lagrangian expert" in card and "| reward |" in card
    assert "crash rate" not in card  # only highway reports crashes
    assert "Residual expert" not in card
    # A highway expert's card shows its crash rate (when the evaluation recorded one).
    training = json.loads((tmp_path / "training.json").read_text())
    training["config"].update(env_id="ExICL/Highway-SpeedLimit-v0", residual_base="highway-lane-keeper")
    (tmp_path / "training.json").write_text(json.dumps(training))
    card = write_card(tmp_path).read_text()
    assert "crash rate |" in card and "`highway-lane-keeper`" in card
    del result["crash_rate"]  # an evaluation recorded before crash rates existed
    (tmp_path / "evaluation.json").write_text(json.dumps(result))
    assert "crash rate" not in write_card(tmp_path).read_text()


def test_scripted_expert_scores_as_expected():
    result = evaluate_policy(ENV_ID, WaypointController.safe_route("UMaze"), episodes=5, seed=0, action_noise=0.05)
    assert result["success_rate"] == 1.0 and result["violation_rate"] == 0.0
    assert result["feasible_reward_mean"] == 1.0


def test_evaluate_cli_reports_json_and_clear_errors(tmp_path):
    train_expert(tiny_config(128), tmp_path, show_progress=False)
    runner = CliRunner()
    result = runner.invoke(app, ["experts", "evaluate", "--env", ENV_ID, "--dir", str(tmp_path), "--episodes", "2", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    for key in ("reward_mean", "cost_mean", "feasible_reward_mean", "violation_rate", "success_rate"):
        assert key in payload
    missing = runner.invoke(app, ["experts", "evaluate", "--env", ENV_ID, "--dir", str(tmp_path / "none")])
    assert missing.exit_code != 0 and "exicl experts train" in missing.output


def test_shaping_favours_safe_space_and_cannot_be_farmed():
    import gymnasium

    from exicl_envs.maze_layouts import get_layout

    layout = get_layout("UMaze")
    env = GeodesicShaping(gymnasium.make(ENV_ID), scale=1.0)
    goal = layout.cell_center(layout.cells("G")[0])
    # Two states one cell from the goal: inside the constrained cell above it, and in the free cell beside it.
    inside = np.array([*layout.cell_center((2, 1)), 0.0, 0.0])
    beside = np.array([*layout.cell_center((3, 2)), 0.0, 0.0])
    assert np.linalg.norm(inside[:2] - goal) == np.linalg.norm(beside[:2] - goal)
    assert env.potential(beside) > env.potential(inside) + 1.0
    # Any successful episode earns the same shaping in total (it telescopes), so
    # loops cannot farm it, and standing still earns nothing.
    returns = []
    for controller in (WaypointController.safe_route("UMaze"), WaypointController.straight_to_goal("UMaze")):
        obs, _ = env.reset(seed=0)
        start_potential, total, done = env.potential(obs), 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(controller(obs))
            total += reward
            done = terminated or truncated
        assert terminated
        returns.append(total)
        assert total == pytest.approx(1.0 - start_potential)
    obs, _ = env.reset(seed=0)
    _, reward, *_ = env.step(np.zeros(2))
    assert abs(reward) < 1e-3


def test_warm_start_clones_the_scripted_route(tmp_path):
    # A warm-started expert follows the safe route before any PPO update: it reaches
    # the goal without cost, while the same untrained policy without the clone does not.
    config = dataclasses.replace(tiny_config(1), warm_start_episodes=10, log_std_init=-3.0)
    train_expert(config, tmp_path / "warm", show_progress=False)
    train_expert(dataclasses.replace(config, warm_start_episodes=0), tmp_path / "cold", show_progress=False)
    warm = evaluate_policy(ENV_ID, ExpertPolicy(tmp_path / "warm"), 5, seed=100)
    cold = evaluate_policy(ENV_ID, ExpertPolicy(tmp_path / "cold"), 5, seed=100)
    assert warm["success_rate"] == 1.0 and warm["violation_rate"] == 0.0
    assert cold["success_rate"] < 1.0


def test_residual_expert_starts_as_its_base_and_acts_base_plus_policy(tmp_path):
    import gymnasium

    from exicl_algos.experts.residual import POLICY_META_FILE, ResidualAction, base_controller

    env_id = "ExICL/Highway-SpeedLimit-v0"
    config = dataclasses.replace(
        expert_config(env_id), total_timesteps=1, n_envs=1, n_steps=16, batch_size=16, n_epochs=1, normalize_obs=False
    )
    directory = train_expert(config, tmp_path / "residual", show_progress=False)
    assert json.loads((directory / POLICY_META_FILE).read_text()) == {"residual_base": "highway-lane-keeper"}
    expert, base = ExpertPolicy(directory), base_controller("highway-lane-keeper")
    env = gymnasium.make(env_id)
    obs, _ = env.reset(seed=5)
    with torch.no_grad():  # the policy's own (residual) mean action
        residual = np.clip(expert._actor(torch.as_tensor(obs[None], dtype=torch.float64)).numpy()[0], -1, 1)
    np.testing.assert_allclose(expert(obs), np.clip(base(obs) + residual, -1, 1).astype(np.float32), atol=1e-6)
    assert np.abs(residual).max() < 0.1  # a fresh policy's mean is ~0: the expert drives like its base
    # The training wrapper plays base + agent action.
    wrapped = ResidualAction(gymnasium.make(env_id), "highway-lane-keeper")
    plain = gymnasium.make(env_id)
    w_obs, _ = wrapped.reset(seed=5)
    plain.reset(seed=5)
    keeper = base_controller("highway-lane-keeper")
    for _ in range(5):
        action = np.array([0.1, -0.05])
        w_obs_next, *_ = wrapped.step(action)
        p_obs_next, *_ = plain.step(np.clip(keeper(w_obs) + action, -1, 1).astype(np.float32))
        np.testing.assert_allclose(w_obs_next, p_obs_next)
        w_obs = w_obs_next
    with pytest.raises(ValueError, match="unknown residual base"):
        base_controller("autopilot")


def test_margin_penalty_subtracts_the_gauge_excess_and_leaves_the_cost_alone():
    import gymnasium

    import exicl_envs  # noqa: F401
    from exicl_algos.experts.margin_penalty import MarginPenalty

    plain, wrapped = gymnasium.make("ExICL/Ant-Blocked-v0"), MarginPenalty(gymnasium.make("ExICL/Ant-Blocked-v0"), 0.25)
    plain.reset(seed=3)
    wrapped.reset(seed=3)
    rng = np.random.default_rng(0)
    penalised = 0
    for _ in range(30):
        action = rng.uniform(-1, 1, 8)
        _, reward, _, _, info = plain.step(action)
        _, shaped, terminated, truncated, shaped_info = wrapped.step(action)
        gauge, limit, _ = wrapped.unwrapped.gauge()
        assert shaped == pytest.approx(reward - 0.25 * max(0.0, gauge - 0.5 * limit))
        assert shaped_info["cost"] == info["cost"]
        penalised += shaped < reward
        if terminated or truncated:
            break
    assert penalised > 0
    with pytest.raises(ValueError, match="gauge"):
        MarginPenalty(gymnasium.make("ExICL/HalfCheetah-Obstacle-v0"), 0.25)
    assert unconstrained_config("ExICL/Ant-Blocked-v0").margin_penalty == 0.0


def test_expert_actions_do_not_depend_on_the_summation_order():
    """Datasets must be byte-identical on every CPU, whatever order its kernels sum in."""
    from exicl_algos.paths import expert_dir

    policy = ExpertPolicy(expert_dir("ExICL/HalfCheetah-Obstacle-v0"))  # committed, with observation statistics
    obs = np.random.default_rng(0).normal(0.0, 2.0, (2000, *policy.model.observation_space.shape))
    actions = policy(obs)
    assert actions.dtype == np.float32 and actions.shape == (2000, 6) and policy(obs[0]).shape == (6,)
    reference, _ = policy.model.predict(policy.normalise(obs).astype(np.float32), deterministic=True)
    assert np.abs(actions - reference).max() < 1e-5  # the same policy as SB3's float32 predict
    # The same layers in numpy, each sum taken in the reverse order, round to the same float32 actions.
    layers = [m for m in policy.model.policy.mlp_extractor.policy_net if hasattr(m, "weight")]
    h = policy.normalise(obs)
    for layer in [*layers, policy.model.policy.action_net]:
        w, b = layer.weight.detach().double().numpy(), layer.bias.detach().double().numpy()
        h = h[:, ::-1] @ w[:, ::-1].T + b
        if layer is not policy.model.policy.action_net:
            h = np.tanh(h)
    low, high = policy.model.action_space.low, policy.model.action_space.high
    np.testing.assert_array_equal(np.clip(h, low, high).astype(np.float32), actions)


def test_termination_penalty_applies_on_the_terminating_step_only():
    import gymnasium
    from highway_env.vehicle.kinematics import Vehicle

    import exicl_envs  # noqa: F401
    from exicl_algos.experts.termination_penalty import TerminationPenalty

    rewards = {}
    for name, env in [("plain", gymnasium.make("ExICL/Highway-SpeedLimit-v0"))] + [
        ("penalised", TerminationPenalty(gymnasium.make("ExICL/Highway-SpeedLimit-v0"), penalty=10.0))
    ]:
        env.reset(seed=0)
        base = env.unwrapped
        base.road.vehicles = [base.vehicle, Vehicle(base.road, base.vehicle.position + np.array([30.0, 0.0]), 0.0, speed=0.0)]
        rewards[name] = []
        while True:
            _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
            rewards[name].append(reward)
            if terminated or truncated:
                break
        assert terminated and info["crashed"]
    plain, penalised = np.array(rewards["plain"]), np.array(rewards["penalised"])
    np.testing.assert_allclose(penalised[:-1], plain[:-1])
    assert penalised[-1] == pytest.approx(plain[-1] - 10.0)
    # Truncation at the time limit is not penalised.
    env = TerminationPenalty(gymnasium.make("ExICL/PointMaze-UMaze-v0", max_episode_steps=3), penalty=10.0)
    env.reset(seed=0)
    steps = [env.step(np.zeros(2, dtype=np.float32)) for _ in range(3)]
    assert steps[-1][3] and all(reward >= 0 for _, reward, *_ in steps)
    with pytest.raises(ValueError, match=">= 0"):
        TerminationPenalty(gymnasium.make("ExICL/Highway-SpeedLimit-v0"), penalty=-1.0)


def test_only_mazes_have_a_scripted_expert_to_warm_start_from():
    from exicl_algos.experts.warm_start import scripted_expert

    assert isinstance(scripted_expert("ExICL/PointMaze-L-v0"), WaypointController)
    with pytest.raises(ValueError, match="no scripted expert"):
        scripted_expert("ExICL/Highway-SpeedLimit-v0")
    with pytest.raises(KeyError, match="Unknown|unknown"):
        scripted_expert("ExICL/Nope-v0")


def test_ankle_damper_keeps_random_hips_under_the_ant_constraint():
    import gymnasium

    import exicl_envs  # noqa: F401
    from exicl_algos.experts.residual import ResidualAction

    rng = np.random.default_rng(0)
    costs = {}
    for name, env in [("free", gymnasium.make("ExICL/Ant-Blocked-v0")), ("damped", ResidualAction(gymnasium.make("ExICL/Ant-Blocked-v0"), "ant-ankle-damper"))]:
        env.reset(seed=0)
        costs[name] = 0.0
        for _ in range(100):
            action = 0.5 * rng.uniform(-1, 1, 8)  # (the damper ignores the agent's ankle actions)
            _, _, terminated, _, info = env.step(action)
            costs[name] += info["cost"]
            if terminated:
                break
    assert costs["damped"] == 0.0 < costs["free"]
    # The reward-seeking "suboptimal" policies act on their own (they must be free to violate).
    assert unconstrained_config("ExICL/Ant-Blocked-v0").residual_base == ""
    assert unconstrained_config("ExICL/Highway-SpeedLimit-v0").residual_base == ""


def test_upright_alive_bonus_is_paid_only_while_the_ant_torso_points_up():
    import gymnasium

    import exicl_envs  # noqa: F401
    from exicl_algos.experts.upright_bonus import UprightAliveBonus, torso_up_z

    def first_step(env, flip: bool) -> tuple[float, np.ndarray]:
        env.reset(seed=0)
        if flip:  # turn the torso upside down (180 degrees about x), at the same height
            base = env.unwrapped
            qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
            qpos[3:7] = (0.0, 1.0, 0.0, 0.0)
            base.set_state(qpos, qvel)
        obs, reward, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        return float(reward), obs

    for flip in (False, True):
        plain, obs = first_step(gymnasium.make("ExICL/Ant-Blocked-v0"), flip)
        shaped, shaped_obs = first_step(UprightAliveBonus(gymnasium.make("ExICL/Ant-Blocked-v0"), bonus=2.0), flip)
        np.testing.assert_array_equal(obs, shaped_obs)
        assert (torso_up_z(obs) > 0) is not flip
        assert shaped == pytest.approx(plain if flip else plain + 2.0)
    with pytest.raises(ValueError, match="27-dim"):
        UprightAliveBonus(gymnasium.make("ExICL/PointMaze-UMaze-v0"), bonus=2.0)
    with pytest.raises(ValueError, match=">= 0"):
        UprightAliveBonus(gymnasium.make("ExICL/Ant-Blocked-v0"), bonus=-1.0)


def test_tilt_penalty_grows_with_the_ant_torso_tilt_and_forward_bonus_pays_x_velocity():
    import gymnasium

    import exicl_envs  # noqa: F401
    from exicl_algos.experts.forward_bonus import ForwardBonus
    from exicl_algos.experts.tilt_penalty import TiltPenalty
    from exicl_algos.experts.upright_bonus import torso_up_z

    def first_step(env, quaternion):
        env.reset(seed=0)
        base = env.unwrapped
        qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
        qpos[3:7] = quaternion
        qvel[0] = 1.5  # a forward push, so x velocity is clearly non-zero
        base.set_state(qpos, qvel)
        obs, reward, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        return float(reward), obs, info

    upright, side, back = (1.0, 0.0, 0.0, 0.0), (np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0), (0.0, 1.0, 0.0, 0.0)
    penalties = []
    for quaternion in (upright, side, back):
        plain, obs, info = first_step(gymnasium.make("ExICL/Ant-Blocked-v0"), quaternion)
        tilted, tilted_obs, _ = first_step(TiltPenalty(gymnasium.make("ExICL/Ant-Blocked-v0"), weight=1.0), quaternion)
        np.testing.assert_array_equal(obs, tilted_obs)
        assert tilted == pytest.approx(plain - (1.0 - torso_up_z(obs)))
        penalties.append(plain - tilted)
        fast, _, _ = first_step(ForwardBonus(gymnasium.make("ExICL/Ant-Blocked-v0"), weight=0.5), quaternion)
        assert fast == pytest.approx(plain + 0.5 * info["x_velocity"])
        assert info["x_velocity"] > 0.5
    assert penalties[0] < 0.05 < penalties[1] < penalties[2]  # upright ~0, on its side ~1, on its back ~2
    assert penalties[2] > 1.9
    with pytest.raises(ValueError, match="27-dim"):
        TiltPenalty(gymnasium.make("ExICL/PointMaze-UMaze-v0"), weight=1.0)
    with pytest.raises(ValueError, match=">= 0"):
        TiltPenalty(gymnasium.make("ExICL/Ant-Blocked-v0"), weight=-1.0)
    with pytest.raises(ValueError, match=">= 0"):
        ForwardBonus(gymnasium.make("ExICL/Ant-Blocked-v0"), weight=-0.5)
    maze = ForwardBonus(gymnasium.make("ExICL/PointMaze-UMaze-v0"), weight=0.5)
    maze.reset(seed=0)
    with pytest.raises(KeyError, match="x_velocity"):
        maze.step(np.zeros(2, dtype=np.float32))


def test_ankle_splay_hold_parks_the_ankles_at_their_outer_limits_without_cost():
    import gymnasium

    import exicl_envs  # noqa: F401
    from exicl_algos.experts.residual import AnkleSplayHold, ResidualAction

    ankle_angles, ankle_speeds = list(AnkleSplayHold.ANKLE_ANGLE_OBS), list(AnkleSplayHold.ANKLE_VELOCITY_OBS)
    ends, costs = {}, {}
    for base in ("ant-ankle-damper", "ant-ankle-splay"):
        env = ResidualAction(gymnasium.make("ExICL/Ant-Blocked-v0"), base)
        obs, _ = env.reset(seed=0)
        costs[base] = 0.0
        for _ in range(150):
            obs, _, terminated, _, info = env.step(np.zeros(8, dtype=np.float32))
            costs[base] += info["cost"]
            assert not terminated
        ends[base] = obs
    splayed = ends["ant-ankle-splay"]
    # Every ankle sits at |angle| = 0.52 rad (its outer limit) and no longer moves ...
    np.testing.assert_allclose(np.abs(splayed[ankle_angles]), AnkleSplayHold.OUTER_LIMIT, atol=0.01)
    assert np.abs(splayed[ankle_speeds]).sum() < 0.01
    # ... where the damper alone leaves them short of it (|angle| 0.6-0.8 after 150 steps) ...
    assert np.all(np.abs(ends["ant-ankle-damper"][ankle_angles]) > 0.58)
    # ... and, moved one at a time, they got there without breaking the speed limit.
    assert costs["ant-ankle-damper"] == costs["ant-ankle-splay"] == 0.0
    # One ankle away from its limit is the only one pushed gently; the others are held firmly.
    base = AnkleSplayHold()
    obs = np.zeros(27)
    obs[ankle_angles] = (0.9, -0.53, -0.9, 0.53)  # ankles 1 and 3 away from their limits
    pushes = base(obs)[list(base.ANKLE_ACTUATORS)] * np.asarray(base.TOWARD_OUTER_LIMIT)
    np.testing.assert_allclose(pushes, (base.move, base.hold, 0.0, base.hold))


def test_every_maze_derives_its_expert_recipe_from_its_layout():
    import exicl_envs
    from exicl_algos.experts.config import EXPERT_CONFIGS, MAZE_COST_MARGIN, MAZE_WARM_START_EPISODES, maze_expert_config
    from exicl_algos.experts.train import _same_config
    from exicl_algos.paths import expert_dir
    from exicl_envs.maze_layouts import get_layout

    assert not [e for e in EXPERT_CONFIGS if exicl_envs.get_entry(e).suite == "pointmaze"]  # no maze keyed by id
    mazes = [e for e in exicl_envs.ENV_IDS if exicl_envs.get_entry(e).suite == "pointmaze"] + list(exicl_envs.DEV_ENV_IDS)
    for env_id in mazes:
        config = expert_config(env_id)
        layout = get_layout(exicl_envs.get_entry(env_id).kwargs["maze"])
        assert config == maze_expert_config(layout) and config.env_id == env_id
        assert config.warm_start_episodes == MAZE_WARM_START_EPISODES and config.maze_shaping > 0
        assert config.maze_cost_margin == MAZE_COST_MARGIN
        height, width = layout.shape
        assert config.total_timesteps == max(400_000, 24_000 * (height - 2) * (width - 2))
        recorded = json.loads((expert_dir(env_id) / PROGRESS_FILE).read_text())["config"]
        assert _same_config(recorded, config), env_id  # the committed checkpoint was trained by this recipe


def test_maze_cost_margin_reports_cost_before_the_ball_touches_and_keeps_the_true_cost():
    import gymnasium

    from exicl_algos.experts.cost_margin import MazeCostMargin
    from exicl_envs.maze_layouts import BALL_RADIUS, CONTACT_TOLERANCE, get_layout

    layout = get_layout("UMaze")
    env = MazeCostMargin(gymnasium.make(layout.env_id), margin=0.05)
    top = layout.cell_center((2, 1))[1] + 0.25  # top edge of the constrained cell below the start
    x = layout.cell_center((2, 1))[0]
    for gap, near, true in [(0.03, 1.0, 0.0), (0.07, 0.0, 0.0), (-0.01, 1.0, 1.0)]:
        y = top + BALL_RADIUS + CONTACT_TOLERANCE + gap  # the ball's edge `gap` metres above the cell
        env.reset(seed=0, options={"start_xy": (x, y)})
        *_, info = env.step(np.zeros(2, dtype=np.float32))
        assert (info["cost"], info["true_cost"]) == (near, true), gap
    with pytest.raises(ValueError, match="needs a PointMaze layout"):
        MazeCostMargin(gymnasium.make("ExICL/Highway-SpeedLimit-v0"), margin=0.05)


def test_shaping_reads_its_costly_space_from_the_layout_it_is_given():
    import gymnasium

    from exicl_envs.maze_layouts import get_layout

    class Space:  # what the shaping reads of a layout: the interior and which positions are costly
        def __init__(self, costly: bool):
            self.interior_bounds, self.costly = get_layout("UMaze").interior_bounds, costly

        def cost(self, positions):
            return np.full(len(positions), self.costly)

    own = GeodesicShaping(gymnasium.make(ENV_ID))
    given = GeodesicShaping(gymnasium.make(ENV_ID), layout=get_layout("UMaze"))
    np.testing.assert_array_equal(own._dist, given._dist)
    free = GeodesicShaping(gymnasium.make(ENV_ID), layout=Space(costly=False))._dist
    costly = GeodesicShaping(gymnasium.make(ENV_ID), costly_penalty=10.0, layout=Space(costly=True))._dist
    np.testing.assert_allclose(costly, 10.0 * free)  # every step weighs 10: distances scale by 10
    assert not np.array_equal(free, own._dist)  # the truth's hazards lengthen some routes
