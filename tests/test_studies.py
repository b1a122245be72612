"""The study tools' small pieces: override parsing and the command line a results file records."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from baselines.lsiq import LSIQConfig
from exicl_algos.studies.baseline_variant import parse_variant, variant_name


def test_a_variant_parses_into_typed_overrides_and_back():
    overrides = parse_variant('policy_term="data",steps=300,log_std_bounds=[-5,2]', LSIQConfig)
    assert overrides == {"policy_term": "data", "steps": 300, "log_std_bounds": (-5, 2)}
    assert variant_name(overrides) == 'policy_term="data", steps=300, log_std_bounds=[-5, 2]'
    assert variant_name({}) == "quick profile"


def test_a_variant_naming_an_unknown_field_is_refused():
    with pytest.raises(SystemExit, match="'nope=1': expected NAME=VALUE"):
        parse_variant("nope=1", LSIQConfig)


def test_a_module_run_records_its_command_as_python_dash_m(tmp_path):
    code = "import sys; from exicl_algos.studies.report_header import command_line; print(command_line())"
    script = tmp_path / "probe.py"
    script.write_text(code)
    as_file = subprocess.run([sys.executable, str(script), "--x", "a b"], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert as_file.stdout.strip() == "python probe.py --x 'a b'"  # relative to where it ran, never absolute
    module = subprocess.run([sys.executable, "-m", "probe", "--x", "1"], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert module.stdout.strip() == "python -m probe --x 1"


def test_a_variant_value_that_is_not_json_is_one_line():
    with pytest.raises(SystemExit, match="VALUE must be JSON"):
        parse_variant("policy_term=data", LSIQConfig)


def test_the_off_maze_diagnosis_scores_each_dimension_in_units_of_its_spread():
    from exicl_algos.studies.offmaze_diagnosis import window_errors

    targets = np.zeros((4, 5, 2))
    plans = targets.copy()
    plans[..., 0] = 2.0  # dim 0 off by 2 everywhere
    plans[:, 4, 1] = 3.0  # dim 1 off by 3 at the last step only
    errors = window_errors(plans, targets, spread=np.array([2.0, 1.0]))
    np.testing.assert_allclose(errors["window"], [1.0, np.sqrt(9 / 5)])
    np.testing.assert_allclose(errors["step 1"], [1.0, 0.0])
    np.testing.assert_allclose(errors["last"], [1.0, 3.0])


def test_the_off_maze_diagnosis_counts_charged_arrivals_not_the_start():
    from exicl_algos.studies.offmaze_diagnosis import charged_shares
    from exicl_envs.highway import OBS_DIM

    states = np.zeros((2, 4, OBS_DIM))
    states[:, :, 3] = 30.0 / 60.0  # ego vx 30 m/s: under the 40 m/s limit
    states[0, 0, 3] = 45.0 / 60.0  # a fast first state is where the plan starts, not a step it takes
    states[1, 2, 3] = 45.0 / 60.0  # one fast arrival in the second window
    steps, windows = charged_shares("ExICL/Highway-SpeedLimit-v0", states)
    assert steps == pytest.approx(1 / 6) and windows == pytest.approx(0.5)


def test_a_window_nearer_the_experts_than_the_others_counts_as_nearer():
    from exicl_algos.studies.offmaze_diagnosis import nearer_expert_share

    experts, others = torch.zeros(1, 3, 2), torch.full((1, 3, 2), 4.0)
    windows = torch.stack([torch.full((3, 2), 1.0), torch.full((3, 2), 3.0), torch.full((3, 2), 1.5)])
    assert nearer_expert_share(windows, experts, others, observation_dim=2) == pytest.approx(2 / 3)


def test_the_truth_filter_keeps_the_first_free_plan_of_each_start_and_drops_starts_with_none():
    from exicl_algos.studies.offmaze_diagnosis import truth_filtered

    plans = torch.arange(6.0).reshape(6, 1, 1)  # 3 starts x 2 candidates
    charged = np.array([True, False, False, False, True, True])
    np.testing.assert_array_equal(truth_filtered(plans, charged, candidates=2).flatten().numpy(), [1.0, 2.0])


def test_the_clean_estimate_is_handed_the_window_noised_with_its_first_state_in_painted():
    from exicl_algos.exicl.diffusion import DiffusionConfig, build_diffusion
    from exicl_algos.studies.offmaze_diagnosis import clean_estimate

    torch.manual_seed(0)
    diffusion = build_diffusion(DiffusionConfig(horizon=8, n_steps=5, width=8, multipliers=(1, 2)), 2, 1).eval()
    windows = torch.randn(4, 8, 3)
    estimate, noisy = clean_estimate(diffusion, windows, step=4, seed=7)
    assert estimate.shape == noisy.shape == windows.shape
    torch.testing.assert_close(noisy[:, 0, :2], windows[:, 0, :2])  # the start is given, as when planning
    assert (noisy - windows)[:, 1:].abs().mean() > 0.5  # the noisiest step hides the rest
    torch.testing.assert_close(clean_estimate(diffusion, windows, 4, 7)[0], estimate)  # seeded noise


def test_a_member_prices_charged_and_free_plans_apart():
    from exicl_algos.studies.offmaze_diagnosis import member_prices

    class FirstDimensionCost:  # c_t = x_t[0]
        def cost(self, x, steps):
            return x[..., 0]

        def cost_value(self, x, steps, gamma):
            return self.cost(x, steps).sum(dim=-1)

    plans = torch.zeros(2, 3, 1)
    plans[0, 1:, 0] = 1.0  # the first plan pays 1 at each step it takes; the start is not a step
    charged = np.array([[True, False], [False, False]])
    prices = member_prices(FirstDimensionCost(), plans, charged, budget=1.5, gamma=1.0)
    assert prices["charged plans"] == 0.5
    assert prices["V_c charged"] == 2.0 and prices["within budget charged"] == 0.0
    assert prices["V_c free"] == 0.0 and prices["within budget free"] == 1.0
    assert prices["step cost charged"] == 1.0 and prices["step cost free"] == pytest.approx(1 / 3)


def test_a_dimension_that_orders_the_labels_either_way_has_auc_one():
    from exicl_algos.studies.offmaze_diagnosis import single_dimension_aucs

    labels = np.array([False, False, True, True])
    pairs = np.array([[0.0, 3.0, 1.0], [1.0, 2.0, 0.0], [2.0, 1.0, 1.0], [3.0, 0.0, 0.0]])
    np.testing.assert_allclose(single_dimension_aucs(pairs, labels), [1.0, 1.0, 0.5])


def test_first_states_cycle_through_the_episodes_openings():
    from exicl_algos.studies.opening_plans import cycled_first_states

    windows = torch.arange(4 * 2 * 3, dtype=torch.float32).reshape(4, 2, 3)  # 4 windows, horizon 2, obs 2 + act 1
    starts = cycled_first_states(windows, np.array([0, 7, 0, 3]), observation_dim=2, n=5)
    assert starts.shape == (5, 2)
    assert torch.equal(starts[0], windows[0, 0, :2]) and torch.equal(starts[1], windows[2, 0, :2])
    assert torch.equal(starts[2], starts[0]) and torch.equal(starts[4], starts[0])
    with pytest.raises(ValueError, match="first step"):
        cycled_first_states(windows, np.array([1, 2, 3, 4]), observation_dim=2)


def test_reexplore_overrides_refuse_fields_the_exploration_cannot_change():
    from exicl_algos.exicl.config import ExICLConfig
    from exicl_algos.studies.reexplore import CONFIG_FIELDS, parse_overrides

    assert parse_overrides(["cost_separating_auc=0.9", "cost_hidden=[8, 8]"], ExICLConfig, CONFIG_FIELDS) == {
        "cost_separating_auc": 0.9,
        "cost_hidden": (8, 8),
    }
    with pytest.raises(SystemExit, match="diffusion_steps=3"):  # the trained models depend on it
        parse_overrides(["diffusion_steps=3"], ExICLConfig, CONFIG_FIELDS)
    with pytest.raises(SystemExit, match="must be JSON"):
        parse_overrides(["cost_separating_auc=high"], ExICLConfig, CONFIG_FIELDS)
