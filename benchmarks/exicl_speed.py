"""Wall-clock of each stage of one ExICL run, for this code and an earlier commit, on one machine.

    python benchmarks/exicl_speed.py --run runs/leaderboard-quick/pointmaze-umaze/exicl/seed_0 \
        --before 70c2996 --out results/exicl_speed.md

Stages, each on the finished run's models, data and played member (nothing is trained for good):

* ``diffusion step``: one training step of the trajectory model (loss, backward, Adam), its batch size;
* ``value step``: the same for the reward value model;
* ``verification``: one call of the verifier (guided plans from expert starts, the verdict);
* ``constraint update``: the support weights of those plans and one constraint update (the loop's steps);
* ``warm-start support``: the support weights of every offline step (once per run);
* ``planner step``: one replanning of 100 episodes from their reset states (what ``exicl evaluate`` pays each replan).

``--before REV`` checks REV out into a temporary git worktree and measures it in a child
process whose imports come from there; this code is measured the same way, alternately,
``--rounds`` times, and the table keeps the median. One torch thread; run it alone.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGES = ("diffusion step", "value step", "verification", "constraint update", "warm-start support", "planner step")
REPO = Path(__file__).resolve().parents[1]


def _timed(fn, repeats: int) -> float:
    """Median seconds of ``repeats`` calls of ``fn`` after one untimed call (first-call costs)."""
    fn()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def measure(run: Path, repeats: int) -> dict:
    """Seconds per stage (``STAGES``) on ``run``, with the code this process imports."""
    import gymnasium as gym
    import numpy as np
    import torch

    import exicl_algos
    import exicl_envs  # noqa: F401  (registers the envs)
    from exicl_algos.exicl.constraint_update import support_weights, update_constraint
    from exicl_algos.exicl.evaluate import run_planner
    from exicl_algos.exicl.exploration import support_reference
    from exicl_algos.exicl.run_store import load_run
    from exicl_algos.exicl.train import training_windows
    from exicl_algos.exicl.value_model import value_loss
    from exicl_algos.exicl.verifier import DistinctSteps, verify

    torch.set_num_threads(1)
    config, diffusion, value, normalizer, found, _ = load_run(run)
    member, phi = found.select("largest_delta")
    data = training_windows(config)
    x_all = torch.as_tensor(normalizer.normalize(data.windows), dtype=torch.float32)
    experts = x_all[torch.as_tensor(data.is_expert)]
    offline = x_all[~torch.as_tensor(data.is_expert)]
    targets = torch.as_tensor(data.returns / (float(np.abs(data.returns).max()) or 1.0), dtype=torch.float32)
    exploration, obs_dim = config.exploration, data.obs_dim
    generator = torch.Generator().manual_seed(0)
    dims = None if exploration.support_dims is None else torch.as_tensor(exploration.support_dims, dtype=torch.long)
    reference = support_reference(experts, exploration.support_points)
    distinct = DistinctSteps.of(experts)

    def train_step(model, loss_fn):
        optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)

        def step():
            model.train()
            loss = loss_fn()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        return step

    def diffusion_loss():
        batch = x_all[torch.randint(0, len(x_all), (config.batch_size,), generator=generator)]
        return diffusion.loss(batch, batch[:, 0, :obs_dim], generator=generator)

    def reward_loss():
        idx = torch.randint(0, len(x_all), (config.batch_size,), generator=generator)
        return value_loss(value, diffusion.q_sample, diffusion.n_steps, x_all[idx], targets[idx], generator)

    seconds = {
        "diffusion step": _timed(train_step(diffusion, diffusion_loss), repeats),
        "value step": _timed(train_step(value, reward_loss), repeats),
    }
    diffusion.eval()
    value.eval()

    def verification():
        return verify(diffusion, experts, phi, member.lagrange_multiplier, exploration.verifier,
                      lambda x, steps: value(x, steps), generator, distinct, gamma=config.gamma)

    seconds["verification"] = _timed(verification, repeats)
    _, plans = verification()
    optimizer = torch.optim.Adam(phi.parameters(), lr=exploration.learning_rate)

    def constraint_update():
        weights = support_weights(plans.reshape(-1, plans.shape[-1]), reference, exploration.plan_tolerance(), dims=dims)
        update_constraint(phi, optimizer, experts, plans, weights.reshape(plans.shape[:2]), diffusion.alphas_cumprod,
                          exploration.update, [], generator, gamma=config.gamma)

    seconds["constraint update"] = _timed(constraint_update, repeats)
    seconds["warm-start support"] = _timed(
        lambda: support_weights(offline.reshape(-1, offline.shape[-1]), reference, exploration.support_tolerance, dims=dims),
        max(1, repeats // 3),
    )
    envs = [gym.make(config.env_id) for _ in range(100)]
    obs = np.stack([env.reset(seed=5000 + i)[0] for i, env in enumerate(envs)])
    planner = run_planner(run, seed=5000)

    def planner_step():
        planner.reset(len(obs))
        planner(obs)

    seconds["planner step"] = _timed(planner_step, max(1, repeats // 3))
    return {"seconds": seconds, "package": str(Path(exicl_algos.__file__).resolve().parent)}


def _child(run: Path, repeats: int, code: Path) -> dict:
    """:func:`measure` in a fresh process importing the package from ``code``."""
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, __file__, "--measure", "--run", str(run), "--repeats", str(repeats)],
        env=env, cwd=REPO, capture_output=True, text=True,
    )
    if out.returncode != 0:
        raise SystemExit(f"error: measuring {code} failed: {out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(result["package"]) != (code / "exicl_algos").resolve():
        raise SystemExit(f"error: the child imported {result['package']}, not the code in {code}")
    return result["seconds"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished ExICL run directory")
    parser.add_argument("--before", help="the commit to compare with (default: this code only)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating measurements of each code")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per stage and measurement")
    parser.add_argument("--out", type=Path, help="write the table here (markdown)")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)  # the child's mode
    args = parser.parse_args()
    if not (args.run / "run.json").is_file():
        raise SystemExit(f"error: {args.run} is not a finished ExICL run (no run.json)")
    if args.measure:
        print(json.dumps(measure(args.run, args.repeats)))
        return
    from exicl_algos.studies.report_header import report_header

    codes = {"this code": REPO}
    with tempfile.TemporaryDirectory() as tmp:
        if args.before:
            worktree = Path(tmp) / "before"
            made = subprocess.run(["git", "worktree", "add", "--detach", str(worktree), args.before],
                                  cwd=REPO, capture_output=True, text=True)
            if made.returncode != 0:
                raise SystemExit(f"error: cannot check out {args.before}: {made.stderr.strip()}")
            codes = {args.before: worktree, **codes}
        try:
            samples: dict[str, list[dict]] = {name: [] for name in codes}
            for k in range(args.rounds):
                for name, code in codes.items():
                    print(f"round {k + 1}/{args.rounds}: {name}", file=sys.stderr)
                    samples[name].append(_child(args.run.resolve(), args.repeats, code))
        finally:
            if args.before:
                subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=REPO, capture_output=True)
    medians = {name: {s: statistics.median(m[s] for m in runs) for s in STAGES} for name, runs in samples.items()}
    names = list(codes)
    lines = report_header(
        "ExICL speed: seconds per stage",
        f"run `{args.run.as_posix()}`; 1 torch thread, median of {args.rounds} alternating measurements of "
        f"{args.repeats} timed calls each (fewer for the two slow stages).",
    )
    lines += ["| stage | " + " | ".join(f"{n} (s)" for n in names) + (" | speed-up |" if len(names) == 2 else " |"),
              "|---|" + "---:|" * (len(names) + (len(names) == 2))]
    for s in STAGES:
        row = [f"{medians[n][s]:.4f}" for n in names]
        if len(names) == 2:
            row.append(f"{medians[names[0]][s] / medians[names[1]][s]:.2f}x")
        lines.append(f"| {s} | " + " | ".join(row) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        from exicl_algos.atomic import write_text

        write_text(args.out, text)


if __name__ == "__main__":
    main()
