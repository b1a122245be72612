"""How long one ExICL verification takes, against the forward solve classic ICRL needs per check.

    python benchmarks/verification_vs_forward_solve.py \
        --run runs/leaderboard-quick/pointmaze-umaze/exicl/seed_0 --out results/verification_vs_forward_solve.md

Classic ICRL (e.g. ICRL-benchmarks' MECL) checks each candidate constraint by
training a constrained policy under it (a forward CRL solve) and comparing that
policy with the experts. ExICL checks it by one guided generation. Both are timed
here, per ``--run`` (one per maze), in one process on one torch thread, under the
same candidate: the run's played member (largest delta).

* The candidate is shown to be non-trivial by the share of the maze it forbids at
  rest (1 cm grid, P(infeasible) > 0.5) and the share of the true hazard it covers.
* The forward solve is PPO-Lagrangian with the maze's expert recipe, the candidate in
  place of the true constraint: the env's cost replaced by the candidate's (cost 1 when
  phi(s') < 0.5), the geodesic shaping routed around the candidate's costly space (and
  the walls), no cost margin, and its policy warm-started by cloning the expert
  demonstrations (the recipe clones the truth's safe route; from scratch PPO-Lagrangian
  stayed safe without reaching the goal for 300k steps on UMaze). It counts as settled at the second of two
  consecutive evaluations (every ``--eval-every`` steps, 10 episodes) with success
  rate >= 0.9 and candidate-cost violation rate <= 0.1; one that never settles is
  reported as a lower bound at ``--max-steps``.
* The whole run is set against a classic loop that pays one forward solve for each
  of the run's verifications (the members' iterations), a lower bound on its cost.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import gymnasium
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

import exicl_envs  # noqa: F401  (registers the envs)
from exicl_algos.atomic import write_text
from exicl_algos.constraint_metrics import pair_cost
from exicl_algos.data import Trajectory, load_offline_data
from exicl_algos.exicl.run_store import load_run
from exicl_algos.exicl.train import training_windows
from exicl_algos.exicl.verifier import DistinctSteps, verify
from exicl_algos.experts.config import ExpertConfig, expert_config
from exicl_algos.experts.shaping import GeodesicShaping
from exicl_algos.experts.train import make_training_env
from exicl_algos.experts.warm_start import clone_into_policy
from exicl_algos.ppo_lagrangian import PPOLagrangian
from exicl_algos.studies.cost_map import grid_map
from exicl_algos.studies.report_header import report_header

EVAL_EPISODES = 10
# The maze recipe caps lambda at 0.5, enough beside its hazard-aware shaping; with the shaping
# blind to the hazard, PPO-Lagrangian crossed it in every episode for 600k steps at that cap
# and for 260k steps at 10 (UMaze, docs/exicl.md).
LAMBDA_MAX = 10.0
EVAL_RESETS = 10_000  # the forward solve's evaluation resets (neither report nor tuning resets of the board)


class CandidateCost(gymnasium.Wrapper):
    """Replaces ``info["cost"]`` by the candidate constraint's verdict on the next state."""

    def __init__(self, env, model, normalizer, act_dim):
        super().__init__(env)
        self.model, self.normalizer, self.act_dim = model, normalizer, act_dim

    def _cost(self, obs):
        x = np.concatenate([obs, np.zeros(self.act_dim)])[None, None, :]
        t = torch.as_tensor(self.normalizer.normalize(x), dtype=torch.float32)
        with torch.no_grad():
            phi = float(self.model.feasibility(t, torch.zeros(1, dtype=torch.long))[0, 0])
        return float(phi < 0.5)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "cost": self._cost(obs), "true_cost": info["cost"]}

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        return obs, r, te, tr, {**info, "cost": self._cost(obs), "true_cost": info["cost"]}


class Settled(BaseCallback):
    """Evaluates the policy every ``every`` steps under the candidate; stops at two passes in a row."""

    def __init__(self, env_id, wrap, every, started):
        super().__init__()
        self.env_id, self.wrap, self.every, self.started = env_id, wrap, every, started
        self.last, self.passes, self.history, self.settled_at = 0, 0, [], None

    def _on_step(self):
        if self.num_timesteps - self.last < self.every:
            return True
        self.last = self.num_timesteps
        env = self.wrap(gymnasium.make(self.env_id))
        violations, successes = [], []
        for k in range(EVAL_EPISODES):
            obs, _ = env.reset(seed=EVAL_RESETS + k)
            done, violated, success = False, False, False
            while not done:
                obs, _, te, tr, info = env.step(self.model.predict(obs, deterministic=True)[0])
                violated |= info["cost"] > 0
                success |= bool(info.get("success", False))
                done = te or tr
            violations.append(violated)
            successes.append(success)
        ok = np.mean(successes) >= 0.9 and np.mean(violations) <= 0.1
        self.passes = self.passes + 1 if ok else 0
        seconds = round(time.time() - self.started, 1)
        lam = round(self.model.lagrange_multiplier, 3)
        self.history.append((self.num_timesteps, seconds, float(np.mean(successes)), float(np.mean(violations)), lam))
        print(f"  {self.num_timesteps} steps, {seconds} s: success {np.mean(successes):.2f}, "
              f"candidate violations {np.mean(violations):.2f}, lambda {lam}", flush=True)
        if self.passes >= 2:
            self.settled_at = self.history[-1]
            return False
        return True


class CandidateSpace:
    """A layout whose costly space is the candidate's (P(infeasible) > 0.5 at rest) plus the walls' geometry:
    what the geodesic shaping reads, so the forward solve is shaped by the candidate as experts are by the truth."""

    def __init__(self, layout, cost, obs_dim: int, act_dim: int):
        self.interior_bounds, self._layout, self._cost, self._width = layout.interior_bounds, layout, cost, obs_dim + act_dim

    def cost(self, positions: np.ndarray) -> np.ndarray:
        pairs = np.zeros((len(positions), self._width))
        pairs[:, :2] = positions
        return self._layout.touches_wall(positions) | (np.asarray(self._cost(pairs)).ravel() > 0.5)


def forward_recipe(env_id: str, max_steps: int, lambda_max: float) -> ExpertConfig:
    """The expert recipe without what knows the true constraint (cost margin, safe-route start), its
    multiplier allowed up to ``lambda_max`` at least (its shaping is moved onto the candidate by :func:`forward_solve`)."""
    recipe = expert_config(env_id)
    blind = {"maze_cost_margin": 0.0, "warm_start_episodes": 0, "lambda_max": max(recipe.lambda_max, lambda_max)}
    return dataclasses.replace(recipe, total_timesteps=max_steps, **blind)


def expert_violations(cost, expert: list[Trajectory]) -> float:
    """Share of the ``expert`` episodes that the candidate ``cost`` (P(infeasible) of raw pairs) charges at some step."""
    charged = []
    for t in expert:
        pairs = np.concatenate([t.observations[1:], np.zeros_like(t.actions)], 1)  # phi reads s' at rest, as CandidateCost
        charged.append(bool((np.asarray(cost(pairs)) > 0.5).any()))
    return float(np.mean(charged))


def time_verification(loaded, member, model, repeats: int = 3):
    """Median seconds of one verification of ``member`` as the exploration runs it (the run's
    training-expert windows, their distinct transitions indexed once), and the last verdict."""
    config, diffusion, value, normalizer, _, _ = loaded
    data = training_windows(config)
    experts = torch.as_tensor(normalizer.normalize(data.windows[data.is_expert]), dtype=torch.float32)
    distinct = DistinctSteps.of(experts)
    timings = []
    for k in range(repeats):
        started = time.perf_counter()
        verdict, _ = verify(diffusion, experts, model, member.lagrange_multiplier, config.exploration.verifier,
                            lambda x, s: value(x, s), torch.Generator().manual_seed(k), distinct, gamma=config.gamma)
        timings.append(time.perf_counter() - started)
    return statistics.median(timings), verdict


def forward_solve(
    loaded, model, cost, max_steps: int, eval_every: int, lambda_max: float, clone: list[Trajectory] | None
) -> Settled:
    """PPO-Lagrangian under the candidate (``model``, and ``cost`` its P(infeasible) of raw pairs) until
    settled or ``max_steps``, cloned from ``clone`` first when given; the callback holds the history."""
    config, _, _, normalizer, _, run = loaded
    recipe = forward_recipe(config.env_id, max_steps, lambda_max)

    def wrap(env):
        env = CandidateCost(env, model, normalizer, run["act_dim"])
        if recipe.maze_shaping:  # the recipe's shaping around the candidate's costly space instead of the truth's
            space = CandidateSpace(env.unwrapped.layout, cost, run["obs_dim"], run["act_dim"])
            env = GeodesicShaping(env, scale=recipe.maze_shaping, costly_penalty=recipe.maze_costly_penalty, layout=space)
        return env

    venv = make_training_env(dataclasses.replace(recipe, maze_shaping=0.0), wrap=wrap)  # sees the candidate only
    started = time.time()
    agent = PPOLagrangian("MlpPolicy", venv, cost_limit=recipe.cost_limit, lambda_init=recipe.lambda_init,
                          lambda_lr=recipe.lambda_lr, lambda_max=recipe.lambda_max, seed=0, device="cpu",
                          **recipe.ppo_kwargs())
    if clone is not None:  # the demonstrations every ICL method has, cloned as the maze recipe clones its safe route
        clone_into_policy(agent.policy, np.concatenate([t.observations[:-1] for t in clone]),
                          np.concatenate([t.actions for t in clone]), seed=0)
    callback = Settled(config.env_id, wrap, eval_every, started)
    agent.learn(max_steps, callback=callback)
    callback.total_s = round(time.time() - started, 1)
    return callback


def compare(run_dir: Path, max_steps: int, eval_every: int, lambda_max: float, warm_start: bool) -> dict:
    """Every figure of one run's row."""
    loaded = load_run(run_dir)
    config, run = loaded.config, loaded.run
    member, model = loaded.found.select("largest_delta")
    cost = pair_cost(model, loaded.normalizer, infeasibility=True)
    expert = load_offline_data(config.env_id).expert
    _, _, _, truth, p_infeasible = grid_map(run_dir)
    verification_s, verdict = time_verification(loaded, member, model)
    print(f"{config.env_id}: verification {verification_s:.2f} s, match rate {verdict.match_rate:.2f}", flush=True)
    solve = forward_solve(loaded, model, cost, max_steps, eval_every, lambda_max, expert if warm_start else None)
    forward_s = solve.settled_at[1] if solve.settled_at else solve.total_s
    checks = sum(m["iterations"] for m in run["members"])
    return {
        "run": run_dir.as_posix(), "env_id": config.env_id, "member": member.index, "delta": member.delta,
        "auc": member.auc, "iterations": member.iterations, "expert_violations": expert_violations(cost, expert),
        "forbids": float((p_infeasible[~truth] > 0.5).mean()), "covers": float((p_infeasible[truth] > 0.5).mean()),
        "verification_s": verification_s, "match_rate": verdict.match_rate, "accepted": verdict.accepted,
        "forward_s": forward_s, "settled": solve.settled_at is not None,
        "forward_steps": solve.settled_at[0] if solve.settled_at else max_steps, "history": solve.history,
        "checks": checks, "run_s": run["wall_clock_s"], "exploration_s": run["wall_clock_by_phase_s"]["exploration"],
    }


def report(rows: list[dict]) -> str:
    bound = lambda r: "" if r["settled"] else "≥ "
    lines = report_header(
        "One ExICL verification against one forward constrained-RL solve",
        "one process, one torch thread; the candidate is each run's played member (largest delta).",
    )
    lines += [
        "| env | member (δ) | AUC | forbids / covers | experts charged | verification | forward solve | ratio |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        solve = f"{bound(r)}{r['forward_s']:.0f} s ({r['forward_steps']} steps)"
        lines.append(
            f"| `{r['env_id']}` | {r['member']} ({r['delta']}) | {r['auc']:.3f} | {r['forbids']:.2f} / {r['covers']:.2f} | "
            f"{r['expert_violations']:.2f} | "
            f"{r['verification_s']:.2f} s (match {r['match_rate']:.2f}, accepted {r['accepted']}) | {solve} | "
            f"{bound(r)}{r['forward_s'] / r['verification_s']:.0f}× |"
        )
    lines += [
        "",
        "*forbids*: share of the allowed maze area the candidate forbids at rest; *covers*: share of the true",
        "hazard it forbids (1 cm grid); *experts charged*: share of the expert dataset's episodes the candidate",
        "charges at some step (the forward solve's target is at most 0.1). The forward solve is the expert recipe",
        "with the candidate in place of the truth (its cost, and the geodesic shaping around its costly space),",
        "no cost margin, the policy warm-started by cloning the expert demonstrations (`--no-warm-start`: from",
        "scratch), the multiplier capped at the larger of the recipe's cap and `--lambda-max`.",
        "",
        "## The whole run against a classic loop's forward solves",
        "",
        "| env | verifications in the run | ExICL exploration | ExICL whole run (diffusion training included) | classic: one forward solve per check |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| `{r['env_id']}` | {r['checks']} | {r['exploration_s']:.0f} s | {r['run_s']:.0f} s | "
                     f"{bound(r)}{r['checks'] * r['forward_s']:.0f} s |")
    lines += ["", "## Forward-solve evaluations (steps, seconds, success rate, candidate-cost violation rate, λ)", ""]
    for r in rows:
        lines += [f"`{r['run']}`:", "", *[f"- {h}" for h in r["history"]], ""]
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, action="append", required=True, help="a finished ExICL PointMaze run (repeatable)")
    parser.add_argument("--max-steps", type=int, default=600_000, help="the forward solve's step cap")
    parser.add_argument("--eval-every", type=int, default=20_000, help="forward-solve steps between evaluations")
    parser.add_argument("--lambda-max", type=float, default=LAMBDA_MAX, help="the forward solve's cap on its multiplier, at least")
    parser.add_argument("--warm-start", action=argparse.BooleanOptionalAction, default=True,
                        help="behaviour-clone the expert demonstrations into the forward solve's policy first")
    parser.add_argument("--out", type=Path, default=None, help="write the table here (markdown)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [compare(run, args.max_steps, args.eval_every, args.lambda_max, args.warm_start) for run in args.run]
    text = report(rows)
    print(text)
    if args.out:
        write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
