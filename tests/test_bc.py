"""Behaviour cloning: it learns the expert's actions, resumes exactly, and scores through the shared evaluator."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from baselines.bc import BCConfig, load_policy, train_bc
from exicl_algos.checkpoints import load_checkpoint
from exicl_algos.data import load_offline_data
from exicl_algos.methods import RESULT_KEYS, evaluate_run_dir, get_method, read_run


def _expert_pairs(env_id):
    expert = load_offline_data(env_id).expert
    return np.concatenate([t.observations[:-1] for t in expert]), np.concatenate([t.actions for t in expert])


def test_bc_fits_the_expert_actions(tiny_umaze_data, tmp_path):
    torch.set_num_threads(1)
    obs, actions = _expert_pairs(tiny_umaze_data)
    config = BCConfig(tiny_umaze_data, steps=300, batch_size=64, checkpoint_every=100)
    train_bc(config, tmp_path / "bc", progress=False)
    cloned = load_policy(tmp_path / "bc")(obs)
    baseline = np.mean((actions - actions.mean(0)) ** 2)  # the best constant policy
    assert cloned.shape == actions.shape
    assert np.mean((cloned - actions) ** 2) < 0.5 * baseline
    assert np.all(np.abs(cloned) <= 1.0)  # inside the action box


def test_bc_resumes_to_the_same_parameters(tiny_umaze_data, tmp_path):
    torch.set_num_threads(1)
    config = BCConfig(tiny_umaze_data, steps=60, batch_size=32, checkpoint_every=30)
    train_bc(config, tmp_path / "straight", progress=False)
    train_bc(dataclasses.replace(config, steps=30), tmp_path / "resumed", progress=False)
    (tmp_path / "resumed" / "config.json").unlink()  # same run, longer schedule
    train_bc(config, tmp_path / "resumed", progress=False)
    a = load_checkpoint(tmp_path / "straight" / "bc.pt")["modules"]["policy"]
    b = load_checkpoint(tmp_path / "resumed" / "bc.pt")["modules"]["policy"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_bc_refuses_a_different_config_in_the_same_directory(tiny_umaze_data, tmp_path):
    config = BCConfig(tiny_umaze_data, steps=5, batch_size=8)
    train_bc(config, tmp_path / "bc", progress=False)
    with pytest.raises(ValueError, match="different config"):
        train_bc(dataclasses.replace(config, seed=1), tmp_path / "bc", progress=False)


def test_bc_run_scores_with_the_shared_keys(tiny_umaze_data, tmp_path, monkeypatch):
    torch.set_num_threads(1)
    small = BCConfig(tiny_umaze_data, steps=50, batch_size=32)
    monkeypatch.setattr(BCConfig, "for_profile", classmethod(lambda cls, *a: small))
    get_method("bc").train_fn()(tiny_umaze_data, "quick", 0, tmp_path / "bc", progress=False)
    assert read_run(tmp_path / "bc")["method"] == "bc"
    first = evaluate_run_dir(tmp_path / "bc", episodes=3, seed=5)
    assert set(RESULT_KEYS) <= set(first)
    assert first["episodes"] == 3 and first["auc_mean"] is None
    assert evaluate_run_dir(tmp_path / "bc", episodes=3, seed=5) == first  # same seed, same numbers


def test_methods_name_the_problem():
    with pytest.raises(ValueError, match="unknown method 'gail'.*exicl, bc, icsdice"):
        get_method("gail")
    with pytest.raises(FileNotFoundError, match="not a finished run"):
        read_run("/nonexistent/run")
    with pytest.raises(ValueError, match="unknown profile"):
        BCConfig.for_profile("ExICL/PointMaze-UMaze-v0", "huge")


def test_bc_on_the_scarce_expert_track_trains_on_the_subset(tiny_umaze_data, tmp_path):
    from exicl_algos.constraint_metrics import training_experts
    from exicl_algos.data import load_offline_data

    torch.set_num_threads(1)
    experts = load_offline_data(tiny_umaze_data).expert
    get_method("bc").train_fn()(tiny_umaze_data, "quick", 0, tmp_path / "bc", progress=False, expert_episodes=2)
    run, config = read_run(tmp_path / "bc"), json.loads((tmp_path / "bc" / "config.json").read_text())
    subset = training_experts(len(experts), config["held_out_fraction"], 0, 2)
    assert config["expert_episodes"] == 2
    assert run["state_action_pairs"] == sum(len(experts[i].actions) for i in subset)
    with pytest.raises(ValueError, match="expert_episodes must be in"):
        get_method("bc").train_fn()(tiny_umaze_data, "quick", 0, tmp_path / "bc_many", progress=False, expert_episodes=10_000)
    assert not (tmp_path / "bc_many").exists()  # refused before anything is written
