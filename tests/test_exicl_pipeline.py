"""The ExICL pipeline end to end on a tiny dataset (plumbing, resumability, the evaluation JSON)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from exicl_algos.checkpoints import load_checkpoint
from exicl_algos.exicl.config import PAPER_TABLE3, RUN_FORMAT, ExICLConfig, exicl_config, maze_replan_every, paper_table3
from exicl_algos.exicl.constraint_update import ConstraintUpdateConfig
from exicl_algos.exicl.diffusion import DiffusionConfig
from exicl_algos.exicl.evaluate import evaluate_run, run_planner
from exicl_algos.exicl.planner import GridMarginCost
from exicl_algos.exicl.run_store import load_run
from exicl_algos.exicl.train import batch_indices, run_exicl
from exicl_algos.methods import RunConfigError
from exicl_envs.registry import get_entry

ENV_ID = "ExICL/PointMaze-UMaze-v0"


def tiny_config(env_id: str = ENV_ID):
    base = exicl_config(env_id, "quick", seed=0)
    exploration = dataclasses.replace(
        base.exploration,
        deltas=(0.0, 0.1),
        max_iterations=2,
        min_iterations=1,
        warm_start_steps=3,  # the quick maze profile warm-starts phi: exercise it, briefly
        update=ConstraintUpdateConfig(update_steps=2, batch_size=32),
        # A lenient verifier, so this plumbing test always reaches the evaluation of a
        # non-empty set (the verifier's judgement has its own tests in test_verifier).
        verifier=dataclasses.replace(
            base.exploration.verifier, n_plans=16, respaced_steps=4, required_match_rate=0.0,
            expert_step_cost=1e6, plan_step_cost=1e6,
        ),
    )
    return dataclasses.replace(
        base,
        diffusion=DiffusionConfig(horizon=8, n_steps=5, width=8, multipliers=(1, 2)),
        diffusion_steps=20,
        diffusion_target_error=1e-9,  # never reached: the model trains on to the cap, in two stretches
        diffusion_check_every=10,
        diffusion_max_steps=30,
        value_steps=10,
        inverse_dynamics_steps=10,
        inverse_dynamics_lookahead=3,
        batch_size=16,
        checkpoint_every=10,
        exploration=exploration,
    )


def test_run_resumes_and_evaluates(tiny_umaze_data, tmp_path):
    torch.set_num_threads(1)
    out = tmp_path / "run"
    config = tiny_config()
    assert ExICLConfig.from_dict(json.loads(json.dumps(config.as_dict()))) == config
    found = run_exicl(config, out, progress=False)
    assert len(found) == 2
    run = json.loads((out / "run.json").read_text())
    assert run["state_action_pairs"] > 0 and len(run["members"]) == 2
    # The run records its format, and a run of the current one loads.
    assert run["format"] == json.loads((out / "config.json").read_text())["format"] == RUN_FORMAT
    assert load_run(out).config == config
    assert set(run["exploration"]) == {"warm_start"}
    warm = run["exploration"]["warm_start"]  # phi was fitted to the offline windows first, and scored
    assert warm["steps"] == 3 and warm["windows"] > 0 and 0.0 <= warm["auc"] <= 1.0
    from exicl_algos.exicl.feasible_set import FeasibleSet

    assert FeasibleSet.load(out / "constraints").meta == run["exploration"]
    assert all(m["auc"] is None or 0.0 <= m["auc"] <= 1.0 for m in run["members"])
    assert load_checkpoint(out / "inverse_dynamics.pt")["step"] == config.inverse_dynamics_steps
    diffusion_state = load_checkpoint(out / "diffusion.pt")
    assert diffusion_state["step"] == config.diffusion_max_steps == run["diffusion_steps"]
    assert [check["step"] for check in run["diffusion_checks"]] == [20, 30]
    # Rerunning a finished run with the same config changes nothing: no exploration again.
    finished = (out / "run.json").read_text()
    assert run_exicl(config, out, progress=False).members == found.members
    assert (out / "run.json").read_text() == finished
    # A run stopped during the exploration (run.json is written last) resumes: the trained
    # models are not trained again, and the exploration it re-runs on them finds the same
    # members as the uninterrupted run did.
    first_phi = load_checkpoint(out / "constraints" / "member_0.pt")
    (out / "run.json").unlink()
    run_exicl(config, out, progress=False)
    assert load_checkpoint(out / "diffusion.pt")["step"] == config.diffusion_max_steps
    rerun = json.loads((out / "run.json").read_text())
    # The rerun's timings still count the training done by the first process.
    phases = ("diffusion", "value", "inverse_dynamics")
    assert set(rerun["wall_clock_by_phase_s"]) == {*phases, "exploration"}
    for phase in phases:
        assert rerun["wall_clock_by_phase_s"][phase] == run["wall_clock_by_phase_s"][phase]
        assert run["wall_clock_by_phase_s"][phase] >= 0.0  # (None would mean "not recorded")
    assert rerun["wall_clock_s"] == pytest.approx(sum(rerun["wall_clock_by_phase_s"].values()), abs=0.05)
    for before, after in zip(run["members"], rerun["members"], strict=True):
        for timing in ("wall_clock_s", "verification_s"):
            before["extra"].pop(timing), after["extra"].pop(timing)
        assert before == after
    second_phi = load_checkpoint(out / "constraints" / "member_0.pt")
    assert all(torch.equal(first_phi[k], second_phi[k]) for k in first_phi)
    with pytest.raises(ValueError, match="different config"):
        run_exicl(dataclasses.replace(config, seed=1), out, progress=False)
    # Settings only the planner reads: the finished run takes them without exploring again,
    # and the evaluation below plays the planner with the cost margin.
    finished = (out / "run.json").read_text()
    planner_settings = dict(cost_margin=0.1, guide_scale=2.0, selection="feasible_reward", guide_lambda=0.5)
    run_exicl(dataclasses.replace(config, planner=dataclasses.replace(config.planner, **planner_settings)), out, progress=False)
    assert (out / "run.json").read_text() == finished
    assert json.loads((out / "config.json").read_text())["planner"]["cost_margin"] == 0.1
    planner = run_planner(out, seed=0)
    assert planner.sampling.guide_scale == 2.0 != config.exploration.verifier.guide_scale
    assert planner.sampling == dataclasses.replace(config.exploration.verifier, guide_scale=2.0)
    assert isinstance(planner.cost, GridMarginCost) and planner.cost.margin == 0.1
    assert planner.config.selection == "feasible_reward" and planner.lagrange_multiplier == 0.5
    assert found.feasible() == [0, 1]
    result = evaluate_run(out, episodes=2, seed=0)
    for key in ("reward_mean", "reward_std", "cost_mean", "cost_std", "feasible_reward_mean",
                "feasible_reward_std", "violation_rate", "success_rate", "constraint_set_size", "auc_mean",
                "iou_mean", "diversity", "pairs_consumed"):
        assert key in result
    assert 0.0 <= result["iou_mean"] <= 1.0
    assert result["pairs_consumed"] > 0
    assert result["verification_s_mean"] > 0  # efficiency: wall-clock per verification
    # The planner can follow another member: by rule, by index, and from the CLI, with
    # bad choices named before any episode runs.
    from typer.testing import CliRunner

    from exicl_algos.cli import app
    from exicl_algos.methods import evaluate_run_dir

    assert result["selected_member"] == 1  # largest delta, the paper's choice
    assert evaluate_run_dir(out, episodes=1, seed=0, member="smallest_delta")["selected_member"] == 0
    assert evaluate_run_dir(out, episodes=1, seed=0, member=0)["selected_member"] == 0
    runner = CliRunner()
    unknown = runner.invoke(app, ["evaluate", "--run", str(out), "--episodes", "1", "--member", "best"])
    assert unknown.exit_code != 0 and "unknown member 'best'" in unknown.output
    out_of_range = runner.invoke(app, ["evaluate", "--run", str(out), "--episodes", "1", "--member", "7"])
    assert out_of_range.exit_code != 0 and "out of range" in out_of_range.output
    # The Fig. 4 exploration baselines, judged by the same verifier, and the scatter's data.
    from exicl_algos.exicl.set_analysis import run_exploration_baselines, trajectory_costs_by_member

    sets = run_exploration_baselines(out, n=1)
    assert {name: len(s) for name, s in sets.items()} == {"random_noise": 1, "random_init": 1}
    panels = trajectory_costs_by_member(out)
    assert set(panels) == {"ExICL", "random noise", "random init"}
    label, costs = panels["ExICL"][0]
    assert label.startswith("δ=") and np.all(costs["expert"] >= 0)
    assert result["constraint_set_size"] == 2 and result["diversity"]["set_size"] == 2
    # A run whose exploration accepted nothing has no planner to evaluate, and says so.
    index_path = out / "constraints" / "index.json"
    index = json.loads(index_path.read_text())
    for member in index["members"]:
        member["accepted"] = False
    index_path.write_text(json.dumps(index))
    with pytest.raises(ValueError, match="accepted none of its 2 candidate constraints"):
        evaluate_run(out, episodes=1, seed=0)


def test_lookahead_must_fit_in_the_horizon():
    config = exicl_config("ExICL/PointMaze-UMaze-v0")
    assert config.inverse_dynamics_lookahead < config.diffusion.horizon
    with pytest.raises(ValueError, match="inverse_dynamics_lookahead"):
        dataclasses.replace(config, inverse_dynamics_lookahead=config.diffusion.horizon)


def test_the_profiles_planners():
    paper = exicl_config("ExICL/PointMaze-UMaze-v0", "paper")
    assert paper.planner.selection == "value" and paper.planner.lagrange_multiplier(2.5) == 2.5  # the paper's planner
    config = exicl_config("ExICL/PointMaze-UMaze-v0", "quick")
    assert config.planner.selection == "feasible" and config.planner.lagrange_multiplier(2.5) == 0.0  # guided by V_r only
    assert config.planner.sampling(config.exploration.verifier) == config.exploration.verifier  # the verifier's guide scale
    assert exicl_config("ExICL/HalfCheetah-Obstacle-v0", "quick").planner.selection == "value"  # not measured off the mazes
    with pytest.raises(ValueError, match="replan_every"):  # a plan lasts one horizon at most
        dataclasses.replace(config, planner=dataclasses.replace(config.planner, replan_every=config.diffusion.horizon + 1))


def test_a_run_recorded_by_an_older_version_is_refused_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from exicl_algos.cli import app

    config = exicl_config(ENV_ID)
    old = tmp_path / "old"
    old.mkdir()
    recorded = config.as_dict()
    del recorded["format"]  # what every run written before run formats holds
    (old / "config.json").write_text(json.dumps(recorded))
    (old / "run.json").write_text(json.dumps({"method": "exicl", "env_id": ENV_ID, "obs_dim": 4, "act_dim": 2}))
    refusal = rf"{old} was recorded by an older version of ExICL \(run format 1, this version reads {RUN_FORMAT}\); retrain it"
    with pytest.raises(RunConfigError, match=refusal) as refused:
        load_run(old)
    assert "\n" not in str(refused.value)  # one line
    with pytest.raises(RunConfigError, match=refusal):
        run_exicl(config, old, progress=False)  # refused before any data is read or file written
    with pytest.raises(RunConfigError, match="older version"):
        ExICLConfig.from_dict(recorded)
    # The current format with settings this version does not know (or lacks) is refused too.
    with pytest.raises(RunConfigError, match=r"unknown \['planner_step_cost'\]"):
        ExICLConfig.from_dict({**config.as_dict(), "planner_step_cost": None})
    planner = {k: v for k, v in config.as_dict()["planner"].items() if k != "guide_lambda"}
    with pytest.raises(RunConfigError, match=r"PlannerConfig \(missing \['guide_lambda'\]"):
        ExICLConfig.from_dict({**config.as_dict(), "planner": planner})
    # The command line says so in one line, blaming the run directory.
    runner = CliRunner()
    for args, option in [(["evaluate", "--run", str(old), "--episodes", "1"], "--run"),
                         (["train", "--env", ENV_ID, "--out", str(old), "--threads", "1"], "--out")]:
        result = runner.invoke(app, args)
        text = " ".join(result.output.replace("│", " ").split())
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
        assert f"Invalid value for {option}: {old} was recorded by an older version of ExICL" in text
    assert sorted(p.name for p in old.iterdir()) == ["config.json", "run.json"]
    # A run.json of another format is refused whatever its config says.
    (old / "config.json").write_text(json.dumps(config.as_dict()))
    with pytest.raises(RunConfigError, match=refusal):
        load_run(old)


def test_every_maze_gets_one_quick_configuration(tmp_path, monkeypatch):
    """No quick setting depends on which maze it is: the benchmark's, the development ones and
    a user's differ only in their id and in what follows from their episode length."""
    from exicl_algos.exicl import config as config_module
    from exicl_envs import DEV_ENV_IDS, ENV_IDS
    from exicl_envs.maze_layouts import add_layout
    from exicl_envs.registry import ENVS, maze_entry

    monkeypatch.setenv("EXICL_MAZES_DIR", str(tmp_path / "mazes"))
    layout = {"name": "Tiny", "max_episode_steps": 120, "maze_map": [[1, 1, 1, 1], [1, "r", "h", 1], [1, 0, "g", 1], [1, 1, 1, 1]]}
    (tmp_path / "layout.json").write_text(json.dumps(layout))
    user, _ = add_layout(tmp_path / "layout.json")
    monkeypatch.setitem(ENVS, user.env_id, maze_entry(user))  # as a fresh process's import registers it
    mazes = [e for e in ENV_IDS + DEV_ENV_IDS if e.startswith("ExICL/PointMaze-")] + ["ExICL/PointMaze-Tiny-v0"]

    def shared(env_id):
        config = exicl_config(env_id, "quick").as_dict()
        assert config.pop("env_id") == env_id
        assert config["planner"].pop("replan_every") == maze_replan_every(get_entry(env_id).max_episode_steps)
        return config

    reference = shared(mazes[0])
    assert all(shared(env_id) == reference for env_id in mazes[1:])
    # What the old per-maze tables did now comes from the one configuration, on every maze.
    config = exicl_config("ExICL/PointMaze-Tiny-v0", "quick")
    assert config.exploration.plan_support_tolerance == 0.1 < config.exploration.support_tolerance
    assert config.exploration.min_iterations == 30 <= config.exploration.max_iterations
    assert config.exploration.verifier.plan_step_cost is None and config.exploration.diversity_set == "all"
    assert config.cost_fourier_octaves == 2 and config.planner.cost_margin == 0.15
    assert [maze_replan_every(n) for n in (150, 400, 401, 500, 1000)] == [2, 2, 3, 3, 5]
    # The only table keyed by env id left is the paper's published Table 3.
    tables = [name for name, value in vars(config_module).items() if isinstance(value, dict) and set(value) & set(ENVS)]
    assert tables == ["PAPER_TABLE3"]


def test_every_env_off_the_mazes_gets_one_quick_configuration():
    """MuJoCo and Highway share one quick configuration; what differs per env follows from its
    data (the cost model's inputs, chosen by the separating-AUC rule when a run starts)."""
    from exicl_envs import DEV_ENV_IDS, ENV_IDS

    off_maze = [e for e in ENV_IDS + DEV_ENV_IDS if get_entry(e).suite != "pointmaze"]
    assert {get_entry(e).suite for e in off_maze} == {"mujoco", "highway"}
    configs = [exicl_config(e, "quick").as_dict() for e in off_maze]
    assert all(c.pop("env_id") == e for c, e in zip(configs, off_maze))
    assert all(c == configs[0] for c in configs[1:])
    config = exicl_config(off_maze[0], "quick")
    assert config.cost_separating_auc == 0.9 and config.cost_feature_dims is None
    assert config.exploration.min_iterations == 30 and config.exploration.verifier.plan_step_cost is None
    assert config.exploration.match_quantile == 0.9 and config.diffusion_steps == 20_000
    assert config.planner.candidates == 32 and config.planner.selection == "value"


def test_the_paper_profile_of_a_maze_the_paper_does_not_list_takes_the_suites_median_row():
    assert paper_table3("ExICL/PointMaze-L-v0") == PAPER_TABLE3["ExICL/PointMaze-L-v0"]
    # UMaze (10, 0.01, 0.1, 1e-4, 4), 2Walls (100, 0.01, 0.01, 1e-5, 1), L (100, 0.01, 0.001, 1e-5, 4)
    assert paper_table3("ExICL/PointMaze-Island-v0") == (100.0, 0.01, 0.01, 1e-5, 4)
    config = exicl_config("ExICL/PointMaze-Island-v0", "paper")
    assert config.exploration.lambda_init == 100.0 and config.exploration.verifier.guide_scale == 0.01


@pytest.mark.parametrize("ema_decay", [None, 0.9])
def test_training_interrupted_and_resumed_equals_training_straight_through(tmp_path, ema_decay):
    from exicl_algos.exicl.run_store import trained_weights
    from exicl_algos.exicl.train import _train_model

    torch.set_num_threads(1)
    config = dataclasses.replace(tiny_config(), checkpoint_every=5)
    data = torch.randn(64, 3)

    def loss_fn(generator):  # draws from the generator, as the real losses do
        batch = data[torch.randint(0, len(data), (8,), generator=generator)]
        return ((model(batch + 0.1 * torch.randn(batch.shape, generator=generator)) - batch) ** 2).mean()

    weights = {}
    for name, chunks in [("straight", (20,)), ("resumed", (10, 20))]:
        torch.manual_seed(0)
        model = torch.nn.Linear(3, 3)
        for steps in chunks:  # a longer budget on a rerun continues from the checkpoint
            model = torch.nn.Linear(3, 3)  # a fresh process: the weights come from the checkpoint
            _train_model(name, model, loss_fn, steps, config, tmp_path / f"{name}.pt", False, ema_decay)
        weights[name] = model.state_dict()
    assert all(torch.equal(weights["straight"][k], weights["resumed"][k]) for k in weights["straight"])
    checkpoint = load_checkpoint(tmp_path / "straight.pt")
    used = trained_weights(checkpoint)
    assert all(torch.equal(used[k], weights["straight"][k]) for k in used)  # the model ends on what load_run uses
    if ema_decay is None:
        assert "ema" not in checkpoint
    else:  # the average trails the last weights
        assert checkpoint["ema_updates"] == 20
        assert not torch.allclose(checkpoint["ema"]["weight"], checkpoint["model"]["weight"])


def test_the_trajectory_model_trains_on_until_held_out_windows_are_denoised_within_the_target(tmp_path):
    from exicl_algos.exicl.diffusion import Normalizer, build_diffusion
    from exicl_algos.exicl.run_store import trained_weights
    from exicl_algos.exicl.train import train_diffusion

    torch.set_num_threads(1)
    base = dataclasses.replace(tiny_config(), diffusion_steps=10, diffusion_check_every=5, diffusion_max_steps=20)
    windows = torch.randn(32, 8, 6, generator=torch.Generator().manual_seed(0))  # (N, horizon, 4 + 2)
    normalizer = Normalizer().fit(windows.reshape(-1, 6).numpy())

    def train(config, out):
        torch.manual_seed(0)
        diffusion = build_diffusion(config.diffusion, 4, 2)

        def loss_fn(generator):
            batch = windows[torch.randint(0, len(windows), (8,), generator=generator)]
            return diffusion.loss(batch, batch[:, 0, :4], generator=generator)

        out.mkdir()
        _, checks = train_diffusion(config, diffusion, loss_fn, windows[:16], normalizer, out, False)
        return checks, trained_weights(load_checkpoint(out / "diffusion.pt")), load_checkpoint(out / "diffusion.pt")["step"]

    # A target the model cannot reach: it trains to the cap, checked after 10, 15 and 20 steps.
    checks, weights, step = train(dataclasses.replace(base, diffusion_target_error=1e-9), tmp_path / "cap")
    assert [c["step"] for c in checks] == [10, 15, 20] and step == 20 and all(c["error"] > 0 for c in checks)
    # Stretch by stretch it trains exactly as 20 steps straight through would.
    _, straight, _ = train(dataclasses.replace(base, diffusion_steps=20, diffusion_target_error=None), tmp_path / "straight")
    assert all(torch.equal(weights[k], straight[k]) for k in weights)
    # A target met at the first check: no step beyond diffusion_steps.
    met, _, step = train(dataclasses.replace(base, diffusion_target_error=checks[0]["error"]), tmp_path / "met")
    assert met == checks[:1] and step == 10
    # Resumed after the checks were recorded, it trains no further and reports the same checks.
    diffusion = build_diffusion(base.diffusion, 4, 2)
    _, again = train_diffusion(
        dataclasses.replace(base, diffusion_target_error=1e-9), diffusion, None, windows[:16], normalizer, tmp_path / "cap", False
    )
    assert again == checks
    with pytest.raises(ValueError, match="diffusion_max_steps"):
        dataclasses.replace(base, diffusion_target_error=0.1, diffusion_max_steps=5)


def test_resuming_with_a_weight_average_needs_one_in_the_checkpoint(tmp_path):
    from exicl_algos.exicl.train import _train_model

    config = dataclasses.replace(tiny_config(), checkpoint_every=5)
    model = torch.nn.Linear(2, 1)

    def loss_fn(generator):
        return model(torch.randn(4, 2, generator=generator)).pow(2).mean()

    _train_model("plain", model, loss_fn, 5, config, tmp_path / "plain.pt", False)
    with pytest.raises(ValueError, match="without a weight average"):
        _train_model("plain", model, loss_fn, 10, config, tmp_path / "plain.pt", False, ema_decay=0.9)


def test_config_with_support_dims_round_trips_through_json():
    from dataclasses import replace

    config = exicl_config("ExICL/PointMaze-L-v0")
    config = replace(config, exploration=replace(config.exploration, support_dims=(0, 1)))
    assert ExICLConfig.from_dict(json.loads(json.dumps(config.as_dict()))) == config


def test_a_maze_of_ones_own_runs_end_to_end_through_datasets_and_exicl(tmp_path, monkeypatch):
    """A layout file -> exicl mazes add -> datasets -> ExICL (the one quick configuration,
    shrunk) -> evaluate, in one process with no code change for the new maze."""
    import gymnasium

    from exicl_algos.datasets.build import build_env_datasets
    from exicl_algos.exicl.evaluate import evaluate_run
    from exicl_envs.maze_layouts import add_layout, maze_layouts
    from exicl_envs.registry import ENVS, maze_entry, register_all
    from exicl_envs.scripted import WaypointController

    torch.set_num_threads(1)
    monkeypatch.setenv("EXICL_MAZES_DIR", str(tmp_path / "mazes"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("EXICL_NO_VERIFY", "1")  # a scaled build
    # Start top left, goal top right; the straight way crosses a constrained cell.
    layout = {"name": "Hop", "max_episode_steps": 100,
              "maze_map": [[1, 1, 1, 1, 1], [1, "r", "h", "g", 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]}
    (tmp_path / "hop.json").write_text(json.dumps(layout))
    user, _ = add_layout(tmp_path / "hop.json")
    monkeypatch.setitem(ENVS, user.env_id, maze_entry(user))  # what a fresh process's import does
    maze_layouts.cache_clear()
    register_all()
    try:
        assert (1, 2) not in user.safe_route  # the computed safe route goes round the hazard
        route = WaypointController.safe_route("Hop")
        build_env_datasets(user.env_id, None, scale=0.02, policy_overrides={"expert": [route]}, progress=False)
        config = tiny_config(user.env_id)
        assert dataclasses.replace(config, env_id=ENV_ID) == tiny_config()  # the same settings as UMaze
        found = run_exicl(config, tmp_path / "run", progress=False)
        assert len(found) == 2
        result = evaluate_run(tmp_path / "run", episodes=2, seed=5000)
        assert 0.0 <= result["feasible_reward_mean"] <= 1.0 and result["constraint_set_size"] == len(found.feasible())
    finally:
        gymnasium.registry.pop(user.env_id, None)
        monkeypatch.undo()  # the user maze directory goes before the layouts are read again
        maze_layouts.cache_clear()


def test_the_opening_plans_study_reports_each_kind_of_start_and_refuses_a_report_seed(tiny_umaze_data, tmp_path):
    from exicl_algos.studies.opening_plans import report

    torch.set_num_threads(1)
    out = tmp_path / "run"
    run_exicl(dataclasses.replace(tiny_config(), seed=100), out, progress=False)
    text = "\n".join(report(out))
    assert "Protocol: seeds 100; evaluation resets none" in text
    assert "| random training-expert windows (the verifier's starts) |" in text
    assert "| the experts' episode first states (the planner's) |" in text
    report_seed = tmp_path / "report_seed"
    run_exicl(tiny_config(), report_seed, progress=False)
    with pytest.raises(ValueError, match="report seeds"):
        report(report_seed)


def test_the_off_maze_diagnosis_runs_on_a_tuning_seed_and_refuses_a_report_seed(tiny_umaze_data, tmp_path):
    from exicl_algos.studies.offmaze_diagnosis import diagnose

    torch.set_num_threads(1)
    out = tmp_path / "run"
    run_exicl(dataclasses.replace(tiny_config(), seed=100), out, progress=False)
    text = "\n".join(diagnose(out, episodes=2))
    assert "Protocol: seeds 100; evaluation resets 5000-5001" in text
    rows = ("| unguided |", "| reward-guided |", "| held-out experts |", "| planner, unguided (2 episodes) |",
            "| planner, unguided, the plans' own actions (2 episodes) |", "| planner, unguided, replanning every step (2 episodes) |",
            "| diffusion step | clean estimate | noisy input |", "| unguided plans from non-expert starts |",
            "| held-out experts, the network's clean estimate at the least noisy step |",
            "| member | plans charged | V_c, charged plans (median) |")
    for row in rows:
        assert row in text
    assert text.count("- member ") == 2  # each member's last verdict
    assert text.count("(accepted ") == 2  # and its price of plans from the env's first states
    report = tmp_path / "report_seed"
    run_exicl(tiny_config(), report, progress=False)
    with pytest.raises(ValueError, match="report seeds"):
        diagnose(report, episodes=2)


def test_batch_indices_draw_the_opening_share_from_the_episode_starts():
    """The first quarter of a batch comes from the opening windows, the rest is the uniform draw it
    always was; with no share the batch is that uniform draw, number for number."""
    opening = torch.tensor([0, 5, 9])
    uniform = torch.randint(0, 100, (64,), generator=torch.Generator().manual_seed(0))
    idx = batch_indices(100, opening, 0.25, 64, torch.Generator().manual_seed(0))
    assert torch.isin(idx[:16], opening).all() and len(set(idx[:16].tolist())) > 1
    assert torch.equal(idx[16:], uniform[16:])
    assert torch.equal(batch_indices(100, opening, 0.0, 64, torch.Generator().manual_seed(0)), uniform)
    with pytest.raises(ValueError, match="first steps of an episode"):
        batch_indices(100, torch.tensor([], dtype=torch.long), 0.25, 64, torch.Generator().manual_seed(0))


def test_a_config_recorded_before_the_added_settings_reads_as_what_it_did():
    config = exicl_config(ENV_ID)
    from exicl_algos.exicl.config import ADDED_SETTINGS

    recorded = config.as_dict()
    for path in ADDED_SETTINGS:  # as a run recorded before any of them was added
        parent = recorded
        for name in path[:-1]:
            parent = parent[name]
        del parent[path[-1]]
    assert ExICLConfig.from_dict(json.loads(json.dumps(recorded))) == config
    with pytest.raises(ValueError, match="episode_start_share"):
        dataclasses.replace(config, episode_start_share=1.0)
    with pytest.raises(ValueError, match="cost_separating_auc"):
        dataclasses.replace(config, cost_separating_auc=0.3)


def test_a_run_that_trains_and_verifies_on_episode_openings_records_their_tolerance(tiny_umaze_data, tmp_path):
    """episode_start_share and the verifier's opening_share run end to end; the calibrated opening
    tolerance is recorded beside the match tolerance."""
    base = tiny_config()
    verifier = dataclasses.replace(base.exploration.verifier, opening_share=0.25)
    config = dataclasses.replace(
        base, episode_start_share=0.25,
        exploration=dataclasses.replace(base.exploration, match_quantile=0.9, expert_opening_share=0.25, verifier=verifier),
    )
    run_exicl(config, tmp_path / "run", progress=False)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["match_tolerance"] > 0 and run["opening_match_tolerance"] > 0
    assert load_run(tmp_path / "run").config == config


def test_a_run_whose_cost_inputs_are_chosen_from_the_data_records_and_uses_them(tiny_umaze_data, tmp_path):
    from exicl_algos.exicl.feasible_set import FeasibleSet

    config = dataclasses.replace(tiny_config(), cost_separating_auc=0.6)
    run_exicl(config, tmp_path / "run", progress=False)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    dims = run["cost_feature_dims"]
    assert dims and set(dims) <= set(range(run["obs_dim"]))
    found = FeasibleSet.load(tmp_path / "run" / "constraints")
    assert list(found.models[0].feature_dims.tolist()) == dims
    # The rule only chooses phi's inputs: the same run explores again without it, on the same models.
    diffusion_before = load_checkpoint(tmp_path / "run" / "diffusion.pt")["step"]
    others = tuple(d for d in range(run["obs_dim"]) if d not in dims)
    run_exicl(dataclasses.replace(config, cost_separating_auc=None, cost_feature_dims=others), tmp_path / "run", progress=False)
    rerun = json.loads((tmp_path / "run" / "run.json").read_text())
    assert others and rerun["cost_feature_dims"] == list(others)
    assert load_checkpoint(tmp_path / "run" / "diffusion.pt")["step"] == diffusion_before
