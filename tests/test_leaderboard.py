"""The leaderboard: job lists, the resumable results store, aggregation and the written tables."""

import json
from pathlib import Path

import numpy as np
import pytest

from exicl_algos.leaderboard.jobs import Job, load_result, longest_first, run_job, run_jobs, suite_jobs
from exicl_algos.leaderboard.tables import ROW_KEYS, aggregate, markdown, write_tables

STAMP = {"command": "exicl leaderboard --quick", "git_commit": "abc123", "created": "now", "seeds": [0, 1], "versions": {"exicl": "0"}}


def _result(env_id, method, seed, reward, reward_std=0.0, cost=0.0):
    return {
        "env_id": env_id, "method": method, "episodes": 10, "job": {"seed": seed},
        "reward_mean": reward, "reward_std": reward_std, "cost_mean": cost, "cost_std": 0.0,
        "feasible_reward_mean": reward, "feasible_reward_std": reward_std,
        "violation_rate": float(cost > 0), "success_rate": 1.0, "auc_mean": None, "constraint_set_size": None,
    }


def test_the_pool_starts_the_long_jobs_first_and_keeps_the_rest_in_order():
    jobs = suite_jobs("pointmaze", ["bc", "exicl", "icsdice"], seeds=1, quick=True)
    ordered = longest_first(jobs)
    assert sorted(map(repr, ordered)) == sorted(map(repr, jobs))
    assert [j.method for j in ordered[:6]] == ["exicl"] * 3 + ["icsdice"] * 3
    assert ordered[6:] == [j for j in jobs if j.method not in ("exicl", "icsdice")]


def test_suite_jobs_cover_envs_methods_seeds_and_the_expert():
    jobs = suite_jobs("pointmaze", ["bc", "exicl"], seeds=2, quick=True)
    envs = {j.env_id for j in jobs}
    assert envs == {"ExICL/PointMaze-UMaze-v0", "ExICL/PointMaze-2Walls-v0", "ExICL/PointMaze-L-v0"}
    assert len(jobs) == 3 * (1 + 2 * 2)
    assert sum(j.method == "expert" for j in jobs) == 3
    with pytest.raises(ValueError, match="unknown suite"):
        suite_jobs("atari", ["bc"], 1, True)
    with pytest.raises(ValueError, match="unknown method"):
        suite_jobs("pointmaze", ["gail"], 1, True)
    assert {j.episodes for j in jobs} == {20}  # the quick PointMaze protocol
    assert {j.episodes for j in suite_jobs("pointmaze", ["bc"], 1, quick=True, episodes=100)} == {100}
    assert {j.episodes for j in suite_jobs("mujoco", ["bc"], 1, quick=True)} == {10}  # at least 10 off the mazes
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        suite_jobs("pointmaze", ["bc"], 1, True, episodes=0)


def test_aggregate_pools_episode_and_seed_spread():
    env = "ExICL/PointMaze-UMaze-v0"
    rows = aggregate([_result(env, "bc", 0, 1.0, 0.1), _result(env, "bc", 1, 3.0, 0.1), _result(env, "expert", 0, 5.0)])
    assert [r["method"] for r in rows] == ["expert", "bc"]  # the expert row first
    bc = rows[1]
    assert bc["seeds"] == [0, 1] and bc["episodes"] == 20
    assert bc["reward_mean"] == pytest.approx(2.0)
    assert bc["reward_seed_std"] == pytest.approx(1.0)
    assert bc["reward_std"] == pytest.approx(np.sqrt(0.01 + 1.0))  # within-seed + between-seed variance


def test_markdown_bolds_the_best_learned_method_not_the_expert():
    env = "ExICL/HalfCheetah-Obstacle-v0"
    rows = aggregate([_result(env, "expert", 0, 9000.0), _result(env, "bc", 0, 100.0, cost=5.0), _result(env, "exicl", 0, 200.0)])
    text = markdown(rows, STAMP)
    assert "| exicl | 1 | **200.0 ± 0.0** | **0.0 ± 0.0** | **200.0 ± 0.0**" in text
    assert "**9000.0" not in text
    assert "| 0.00 | – | – | – |" in text  # no success rate off the mazes
    assert STAMP["command"] in text and "abc123" in text
    assert "machine: x86_64, 2 cores" in markdown(rows, {**STAMP, "machine": "x86_64, 2 cores, torch CPU kernels AVX2"})
    assert "Failed jobs" not in text
    assert "## Efficiency" not in text  # no method here measured it
    timed = aggregate([{**_result(env, "exicl", 0, 1.0), "pairs_consumed": 2e6, "verification_s_mean": 0.5},
                       {**_result(env, "exicl", 1, 1.0), "pairs_consumed": 4e6, "verification_s_mean": None}])
    assert timed[0]["pairs_consumed"] == pytest.approx(3e6) and timed[0]["verification_s_mean"] == pytest.approx(0.5)
    assert "| ExICL/HalfCheetah-Obstacle-v0 | exicl | 2 | 3e+06 | 0.50 |" in markdown(timed, STAMP)
    failed = markdown(rows, {**STAMP, "failed_jobs": ["ExICL/Walker-LimitedSpeed-v0 exicl seed 0: ValueError: no constraint"]})
    assert "## Failed jobs (no row)\n\n- ExICL/Walker-LimitedSpeed-v0 exicl seed 0: ValueError: no constraint" in failed


def test_tables_are_written_with_the_documented_keys(tmp_path):
    rows = aggregate([_result("ExICL/PointMaze-L-v0", "bc", 0, 0.5)])
    paths = write_tables(rows, STAMP, tmp_path)
    assert [p.name for p in paths] == ["leaderboard.md", "leaderboard.csv", "leaderboard.json"]
    stored = json.loads((tmp_path / "leaderboard.json").read_text())
    assert stored["stamp"]["git_commit"] == "abc123"
    assert set(ROW_KEYS) <= set(stored["rows"][0])
    header = (tmp_path / "leaderboard.csv").read_text().splitlines()[1]
    assert header.split(",") == list(ROW_KEYS)


def test_finished_jobs_are_not_run_again(tiny_umaze_data, tmp_path, monkeypatch):
    import baselines.bc

    small = baselines.bc.BCConfig(tiny_umaze_data, steps=20, batch_size=16)
    monkeypatch.setattr(baselines.bc.BCConfig, "for_profile", classmethod(lambda cls, *a: small))
    job = Job(tiny_umaze_data, "bc", 0, "quick", episodes=2)
    results, errors = run_jobs([job], tmp_path, workers=1, progress=False)
    assert errors == [] and len(results) == 1
    stored = load_result(job, tmp_path)
    assert stored["reward_mean"] == results[0]["reward_mean"]
    evaluation = job.run_dir(tmp_path) / "evaluation.json"
    before = evaluation.stat().st_mtime_ns
    again, _ = run_jobs([job], tmp_path, workers=1, progress=False)
    assert again == [stored] and evaluation.stat().st_mtime_ns == before
    # Other evaluation settings make it a different job.
    assert load_result(Job(tiny_umaze_data, "bc", 0, "quick", episodes=3), tmp_path) is None


def test_a_failing_job_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    monkeypatch.setenv("EXICL_DATA_DIR", str(tmp_path / "no-experts"))  # no committed expert to score
    missing = Job("ExICL/PointMaze-2Walls-v0", "expert", 0, "quick", episodes=1)
    fine = Job("ExICL/PointMaze-2Walls-v0", "bc", 0, "quick", episodes=1)
    (fine.run_dir(tmp_path)).mkdir(parents=True)
    from exicl_algos.methods import get_method

    config = get_method("bc").config_fn()(fine.env_id, fine.profile, fine.seed, None)  # the run a stored score belongs to
    (fine.run_dir(tmp_path) / "config.json").write_text(json.dumps(config))
    stored = {"job": fine.settings(), "env_id": fine.env_id, "method": "bc"}
    (fine.run_dir(tmp_path) / "evaluation.json").write_text(json.dumps(stored))
    results, errors = run_jobs([missing, fine], tmp_path, workers=1, progress=False)
    assert results == [stored]
    assert len(errors) == 1 and "no finished expert" in errors[0] and "expert seed 0" in errors[0]


def test_the_scarce_expert_track_trains_every_method_on_one_seeded_subset():
    from exicl_algos.constraint_metrics import held_out_split, training_experts

    train, held = held_out_split(50, 0.1, 3)
    subset = training_experts(50, 0.1, 3, expert_episodes=5)
    assert len(subset) == 5 and set(subset) <= set(train)  # drawn from the training experts only
    assert np.array_equal(subset, training_experts(50, 0.1, 3, expert_episodes=5))  # the same for every method
    assert not np.array_equal(subset, training_experts(50, 0.1, 4, expert_episodes=5))  # another seed, another draw
    assert np.array_equal(training_experts(50, 0.1, 3), train)  # the default track: every training expert
    for bad in (0, len(train) + 1):
        with pytest.raises(ValueError, match=r"expert_episodes must be in \[1, 45\]"):
            training_experts(50, 0.1, 3, expert_episodes=bad)

    jobs = suite_jobs("pointmaze", ["bc"], 1, True, expert_episodes=5)
    expert_job, bc_job = jobs[0], jobs[1]
    assert bc_job.expert_episodes == 5 and bc_job.settings()["expert_episodes"] == 5
    assert bc_job.run_dir(Path("r")) == Path("r/pointmaze-umaze/bc/seed_0_experts_5")  # apart from the full track's
    assert expert_job.run_dir(Path("r")) == Path("r/pointmaze-umaze/expert/seed_0")  # the expert row is the same
    full = suite_jobs("pointmaze", ["bc"], 1, True)[1]
    assert "expert_episodes" not in full.settings()  # stored results of the full track stay valid
    with pytest.raises(ValueError, match="expert_episodes must be >= 1"):
        suite_jobs("pointmaze", ["bc"], 1, True, expert_episodes=0)


def test_the_board_reports_a_sets_diversity_next_to_its_auc():
    env = "ExICL/PointMaze-UMaze-v0"
    runs = [_result(env, "exicl", s, 1.0, 0.1) for s in (0, 1)]
    for r, l1 in zip(runs, (10.0, 30.0)):
        r["diversity"] = {"mean_pairwise_l1": l1, "std_across_set": 1.0, "mean_pairwise_rank_correlation": 0.5, "set_size": 3}
    rows = aggregate(runs + [_result(env, "bc", 0, 1.0, 0.1)])
    by_method = {r["method"]: r for r in rows}
    assert by_method["exicl"]["set_diversity"] == pytest.approx(20.0) and by_method["bc"]["set_diversity"] is None
    text = markdown(rows, {"command": "c", "git_commit": "x", "created": "t", "seeds": [0, 1], "versions": {}})
    assert by_method["exicl"]["set_rank_correlation"] == pytest.approx(0.5)
    assert "| AUC | IoU | set L1 | set rank corr. |" in text and "| 20.0 | 0.500 |" in text


def _set(candidates, aucs, l1=None, rank=None, accepted=None):
    accepted = len(aucs) if accepted is None else accepted
    return {"candidates": candidates, "accepted": accepted, "aucs": aucs, "std_across_set": None if not accepted else 1.0,
            "mean_pairwise_l1": l1, "mean_pairwise_rank_correlation": rank}


def _comparisons():
    """Two seeds of UMaze and one of L, as set_analysis.compare_exploration returns them."""
    umaze, maze_l = "ExICL/PointMaze-UMaze-v0", "ExICL/PointMaze-L-v0"
    return [
        {"env_id": maze_l, "seed": 0, "sets": {
            "exicl": _set(3, [0.9, 0.7], 5.0, 0.2), "random_noise": _set(3, [], accepted=0),
            "random_init": _set(3, [0.6], accepted=1)}},
        {"env_id": umaze, "seed": 1, "sets": {
            "exicl": _set(3, [0.7, 0.7, 0.7], 4.0, 0.3), "random_noise": _set(5, [], accepted=0),
            "random_init": _set(5, [0.5, 0.6], 1.0, 0.9)}},
        {"env_id": umaze, "seed": 0, "sets": {
            "exicl": _set(3, [0.8, 0.9], 2.0, 0.5), "random_noise": _set(5, [0.6]),
            "random_init": _set(5, [0.4, 0.5, 0.6], 3.0, 0.7)}},
    ]


def test_the_exploration_section_pools_each_sets_seeds(tmp_path):
    from exicl_algos.leaderboard.figures import exploration_comparison
    from exicl_algos.leaderboard.tables import EXPLORATION_KEYS, aggregate_exploration

    rows = aggregate_exploration(_comparisons())
    assert [(r["env_id"], r["set"]) for r in rows] == [
        (env, kind) for env in ("ExICL/PointMaze-UMaze-v0", "ExICL/PointMaze-L-v0")  # the registry's order
        for kind in ("exicl", "random_noise", "random_init")
    ]
    exicl, noise, init = rows[:3]
    assert exicl["seeds"] == [0, 1] and (exicl["accepted"], exicl["candidates"]) == (5, 6)
    assert exicl["accepted_share"] == pytest.approx(5 / 6)
    assert exicl["auc_mean"] == pytest.approx(0.76) and exicl["aucs"] == 5  # every accepted member of both seeds
    assert exicl["mean_pairwise_l1"] == pytest.approx(3.0) and exicl["mean_pairwise_rank_correlation"] == pytest.approx(0.4)
    assert exicl["paired_sets"] == 2
    # One member in one seed, none in the other: no pair, so no pairwise figure.
    assert noise["accepted_share"] == pytest.approx(0.1) and noise["auc_mean"] == pytest.approx(0.6)
    assert noise["mean_pairwise_l1"] is None and noise["paired_sets"] == 0
    assert init["accepted_share"] == pytest.approx(0.5) and init["auc_mean"] == pytest.approx(0.52)
    assert init["mean_pairwise_rank_correlation"] == pytest.approx(0.8)
    stamp = {**STAMP, "command": "exicl leaderboard --exploration-baselines", "exploration_baselines": {"candidates": 5, "sigma": 0.5}}
    text = markdown(aggregate([_result("ExICL/PointMaze-UMaze-v0", "bc", 0, 1.0)]), stamp, rows)
    assert "## Exploration" in text and "got 5 candidate(s) of each" in text
    assert "| ExICL/PointMaze-UMaze-v0 | ExICL | 2 | 5/6 | 0.83 | 0.760 | 3.000 | 0.400 | 2 |" in text
    assert "| ExICL/PointMaze-UMaze-v0 | random noise | 2 | 1/10 | 0.10 | 0.600 | – | – | 0 |" in text
    assert "| ExICL/PointMaze-L-v0 | random noise | 1 | 0/3 | 0.00 | – | – | – | 0 |" in text
    assert "## Exploration" not in markdown([], STAMP)  # off by default
    assert "No finished ExICL job to compare." in markdown([], stamp, [])  # asked for, with nothing to compare
    # Written with the board: the JSON holds the rows and the per-run results, a CSV the rows.
    paths = write_tables(aggregate([_result("ExICL/PointMaze-UMaze-v0", "bc", 0, 1.0)]), stamp, tmp_path, _comparisons())
    assert [p.name for p in paths] == ["leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard_exploration.csv"]
    stored = json.loads((tmp_path / "leaderboard.json").read_text())
    assert stored["exploration"] == rows and stored["exploration_runs"] == _comparisons()
    lines = (tmp_path / "leaderboard_exploration.csv").read_text().splitlines()
    assert lines[0] == "# exicl leaderboard --exploration-baselines | commit abc123"
    assert lines[1].split(",") == list(EXPLORATION_KEYS) and len(lines) == 2 + len(rows)
    assert lines[2].startswith("ExICL/PointMaze-UMaze-v0,exicl,0 1,6,5,")
    # The figure: one file, drawn from the same per-run results.
    (figure,) = exploration_comparison(_comparisons(), tmp_path / "figures", stamp)
    assert figure == tmp_path / "figures" / "exploration_comparison.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 10_000
    assert exploration_comparison([], tmp_path / "figures", stamp) == []


def test_a_stored_run_of_another_config_is_not_reused_and_not_evaluated(tmp_path):
    """An evaluation.json with the job's settings counts only if the run was made with the config
    the method gives the job now: a run of older code is refused, not silently scored."""
    import json

    from exicl_algos.atomic import write_json
    from exicl_algos.leaderboard.jobs import run_is_current
    from exicl_algos.methods import RunConfigError, get_method

    (job,) = [j for j in suite_jobs("pointmaze", ["bc"], seeds=1, quick=True) if j.method == "bc" and "UMaze" in j.env_id]
    out = job.run_dir(tmp_path)
    out.mkdir(parents=True)
    current = get_method("bc").config_fn()(job.env_id, job.profile, job.seed, job.expert_episodes)
    write_json(out / "config.json", current)
    write_json(out / "evaluation.json", {**_result(job.env_id, "bc", job.seed, 1.0), "job": job.settings()})
    assert run_is_current(job, tmp_path) and load_result(job, tmp_path)["reward_mean"] == 1.0
    older = {**json.loads(json.dumps(current)), "steps": current["steps"] + 1}  # as an older version recorded it
    write_json(out / "config.json", older)
    assert not run_is_current(job, tmp_path) and load_result(job, tmp_path) is None
    with pytest.raises(RunConfigError, match="another config"):
        run_job(job, tmp_path)


def test_an_exicl_run_recorded_before_a_setting_was_added_is_still_current(tmp_path):
    """A config.json without a setting added since (``ADDED_SETTINGS``) did what that setting's
    recorded value does, so the run stays the job's; with another value it is not."""
    import json

    from exicl_algos.atomic import write_json
    from exicl_algos.exicl.config import ADDED_SETTINGS
    from exicl_algos.leaderboard.jobs import run_is_current
    from exicl_algos.methods import get_method

    (job,) = [j for j in suite_jobs("pointmaze", ["exicl"], seeds=1, quick=True) if j.method == "exicl" and "UMaze" in j.env_id]
    out = job.run_dir(tmp_path)
    out.mkdir(parents=True)
    current = json.loads(json.dumps(get_method("exicl").config_fn()(job.env_id, job.profile, job.seed, job.expert_episodes)))
    assert current["episode_start_share"] == ADDED_SETTINGS[("episode_start_share",)] == 0.0
    older = {k: v for k, v in current.items() if k != "episode_start_share"}
    older["exploration"]["verifier"] = {k: v for k, v in older["exploration"]["verifier"].items() if not k.startswith("opening")}
    write_json(out / "config.json", older)
    assert run_is_current(job, tmp_path)
    write_json(out / "config.json", {**older, "episode_start_share": 0.5})
    assert not run_is_current(job, tmp_path)
