"""Every expert acts bit for bit the same on every CPU, so the datasets rebuild byte for byte anywhere.

Each env's expert plays a few hundred steps; then subprocesses that force other CPU
kernels recompute, on those observations, the actions of every committed policy:
torch's ATen kernels (``ATEN_CPU_CAPABILITY``), MKL's (``MKL_CBWR``: torch's matmuls),
numpy's SIMD loops (``NPY_DISABLE_CPU_FEATURES``) and OpenBLAS's (``OPENBLAS_CORETYPE``:
numpy's matmuls and norms). They compare the float64 actions, before their rounding to
float32: a kernel-dependent sum shows there at once, where in float32 it flips an action
only now and then (one in the Ant expert's 49 048 steps), and the episode diverges from there.

Run as a script (``python tests/test_expert_determinism.py OUT.npz``), this file loads
every policy, then reads the path of an ``.npz`` of observations from stdin and writes
the policies' actions on them to ``OUT.npz``.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

STEPS = 200  # of each env's expert, closed loop
# Kernels unlike this machine's (where a CPU lacks one, the setting falls back to what it has).
KERNELS = {
    "avx2": {
        "ATEN_CPU_CAPABILITY": "avx2",
        "MKL_CBWR": "AVX2",
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Haswell",
    },
    "generic": {
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_CBWR": "COMPATIBLE",
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Prescott",
    },
}


def _experts():
    """(env id, slug, expert directory) of every env with a committed expert."""
    from exicl_algos.paths import expert_dir
    from exicl_envs.registry import ENV_IDS, get_entry

    return [(e, get_entry(e).slug, expert_dir(e)) for e in ENV_IDS if (expert_dir(e) / "model.zip").is_file()]


def expert_rollouts(steps: int = STEPS) -> dict[str, np.ndarray]:
    """``{slug: observations}``: each env's expert playing ``steps`` steps from seeded resets."""
    import gymnasium

    from exicl_algos.experts.policy import ExpertPolicy

    observations = {}
    for env_id, slug, directory in _experts():
        expert, env = ExpertPolicy(directory), gymnasium.make(env_id)
        obs, _ = env.reset(seed=0)
        visited = []
        for _ in range(steps):
            visited.append(obs)
            obs, _, terminated, truncated, _ = env.step(expert(obs))
            if terminated or truncated:
                obs, _ = env.reset(seed=len(visited))
        env.close()
        observations[slug] = np.array(visited)
    return observations


def committed_policies() -> dict:
    """``{name: (slug, act)}``: each env's expert and suboptimal stages, the residual bases and
    the mazes' "violating" source; ``act`` gives float64 actions, one observation at a time as the build does."""
    from exicl_algos.datasets.sources import SUBOPTIMAL_DIR
    from exicl_algos.experts.policy import ExpertPolicy
    from exicl_algos.experts.residual import BASE_CONTROLLERS, base_actions, base_controller
    from exicl_envs.registry import get_entry
    from exicl_envs.scripted import WaypointController

    def rows(policy):
        return lambda obs: np.array([policy(o) for o in obs], dtype=np.float64)

    policies = {}
    for env_id, slug, directory in _experts():
        stages = sorted((directory / SUBOPTIMAL_DIR).glob("stage_*"))
        for name, path in [("expert", directory), *((f"suboptimal/{stage.name}", stage) for stage in stages)]:
            policies[f"{slug}/{name}"] = (slug, rows(ExpertPolicy(path).action64))
        for base in BASE_CONTROLLERS:
            if base.split("-")[0] == slug.split("-")[0]:  # the "ant-..." bases on the Ant, "highway-..." on highway
                policies[f"{slug}/base/{base}"] = (slug, lambda obs, b=base: base_actions(base_controller(b), obs))
        if get_entry(env_id).suite == "pointmaze":
            maze = get_entry(env_id).kwargs["maze"]  # stateful: a fresh controller plays the observations in order
            policies[f"{slug}/violating"] = (slug, lambda obs, m=maze: rows(WaypointController.straight_to_goal(m))(obs))
    return policies


def actions(policies: dict, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {name: act(observations[slug]) for name, (slug, act) in policies.items()}


def test_every_expert_acts_bit_for_bit_alike_on_every_cpu_kernel(tmp_path):
    processes = {  # they load the policies while the experts play here
        name: subprocess.Popen(
            [sys.executable, __file__, str(tmp_path / f"{name}.npz")],
            env={**os.environ, "OMP_NUM_THREADS": "1", **kernel_env},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for name, kernel_env in KERNELS.items()
    }
    try:
        observations = expert_rollouts()
        np.savez(tmp_path / "observations.npz", **observations)
        for process in processes.values():
            process.stdin.write(f"{tmp_path / 'observations.npz'}\n")
            process.stdin.flush()
        policies = committed_policies()
        assert {"ant-blocked/base/ant-ankle-splay", "highway-speedlimit/base/highway-lane-keeper"} <= set(policies)
        assert sum(name.endswith("/suboptimal/stage_0") for name in policies) == 4  # the stage checkpoints are in
        native = actions(policies, observations)  # in this process's kernels
        for name, process in processes.items():
            output, _ = process.communicate(timeout=300)
            assert process.returncode == 0, f"{name} kernels: the script failed\n{output[-3000:]}"
            other = dict(np.load(tmp_path / f"{name}.npz"))
            assert set(other) == set(native)
            for key, expected in native.items():
                differ = np.flatnonzero((expected != other[key]).reshape(len(expected), -1).any(axis=1))
                assert differ.size == 0, f"{key}: {name} kernels differ at {differ.size} steps, the first {differ[0]}"
    finally:
        for process in processes.values():
            process.kill()


def test_fixed_order_actor_matches_the_torch_actor_and_gives_a_row_the_same_bits_in_a_batch():
    import torch

    from exicl_algos.experts.policy import ExpertPolicy, tree_sum
    from exicl_algos.paths import expert_dir

    policy = ExpertPolicy(expert_dir("ExICL/Ant-Blocked-v0"))  # residual: clip(base + policy)
    obs = np.random.default_rng(0).normal(policy._obs_rms.mean, np.sqrt(policy._obs_rms.var), (300, 27))
    x = policy.normalise(obs)
    with torch.no_grad():
        reference = policy._actor(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(policy._mlp(x), reference, rtol=0, atol=1e-12)  # the same layers
    batch = policy.action64(obs)
    np.testing.assert_array_equal(np.array([policy.action64(o) for o in obs]), batch)
    np.testing.assert_array_equal(policy(obs), batch.astype(np.float32))
    assert tree_sum(np.array([1.0, 1e16, -1e16, 1.0])) == 0.0  # (1 + -1e16) + (1e16 + 1): the order is the tree's
    with pytest.raises(ValueError, match="power-of-two"):
        tree_sum(np.ones(3))


if __name__ == "__main__":
    import torch

    torch.set_num_threads(1)  # as the build runs
    loaded = committed_policies()
    np.savez(sys.argv[1], **actions(loaded, dict(np.load(sys.stdin.readline().strip()))))
