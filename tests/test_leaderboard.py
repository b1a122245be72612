"""The leaderboard: job lists, the resumable results store, aggregation and the written tables."""

import json
from pathlib import Path

import numpy as np
import pytest

from exicl_algos.leaderboard.jobs import Job, load_result, longest_first, run_jobs, suite_jobs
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
    assert [j.method for j in ordered[:3]] == ["exicl"] * 3
    assert ordered[3:] == [j for j in jobs if j.method != "exicl"]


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
