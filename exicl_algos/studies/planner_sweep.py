"""Sweep the ExICL planner of a finished run over guides, multipliers and lookaheads.

    python -m exicl_algos.studies.planner_sweep --run runs/dev/2walls --guide oracle --guide member:largest_delta \
        --lambdas 1 5 20 --lookaheads 1 4 8 --episodes 20 --out runs/studies/planner_sweep/2walls.md

Every row plays the run's planner (its diffusion model, reward value, replanning
interval and candidates) for the same seeded episodes, changing one of:

* the **guide**: ``member:K`` (a feasible-set member, ``K`` an index or a
  ``FeasibleSet.select`` rule) or ``oracle``, a smoothed version of the maze's
  ground-truth cost (constrained cells and outer walls). The oracle separates
  what the planner can do from what the learned constraint lets it do: a maze
  the planner fails under the oracle cannot be fixed by learning a better cost.
* the **multiplier** lambda of the guide (default: the run's ``planner.guide_lambda``,
  else the member's own; the oracle's: 1).
* the **candidates** sampled per replanning and the **replanning interval**
  (``--candidates``, ``--replan-every``; default: the run's), and how the
  candidates are chosen (``--selections``: ``value``, ``feasible`` or
  ``feasible_reward``, ``verifier.PLAN_SELECTIONS``; default: the run's ``planner.selection``),
  with the per-step cost of the budget those rules hold plans to (``--plan-step-costs``,
  the verifier's ``plan_step_cost``; default: the run's).
* the **cost margin** (``--cost-margins``): each planned step pays the worst cost
  within that normalised distance (``planner.planner_cost``, as ``exicl evaluate``
  plays ``planner.cost_margin``).
* the **lookahead** k of the inverse dynamics a = g(s_t, s_{t+k}). The run's
  model is used for its own k; others are trained here (seeded, same data and
  steps as ``exicl train``), which takes about 2 minutes each. ``--tracker-seed``
  retrains with another seed, which also redraws the held-out expert split.

The ground truth is read here for the oracle and for scoring only; this is
evaluation code, never a learner.
"""

from __future__ import annotations

import argparse
import itertools
import time
from dataclasses import replace
from pathlib import Path

import torch

from exicl_algos.atomic import write_text
from exicl_algos.evaluation import evaluate_batched_policy
from exicl_algos.exicl.config import ExICLConfig
from exicl_algos.exicl.diffusion import Normalizer
from exicl_algos.exicl.feasible_set import parse_selection
from exicl_algos.exicl.inverse_dynamics import InverseDynamics
from exicl_algos.exicl.planner import (
    DiffusionPlanner,
    GridMarginCost,
    discounted_sum,
    planner_cost,
)
from exicl_algos.exicl.run_store import load_inverse_dynamics, load_run
from exicl_algos.exicl.train import train_inverse_dynamics, training_windows
from exicl_algos.exicl.verifier import PLAN_SELECTIONS, plan_cost_budget
from exicl_algos.protocol import check_study, study_header
from exicl_algos.studies.report_header import command_line
from exicl_envs.maze_layouts import (
    BALL_RADIUS,
    CELL_SIZE,
    CONTACT_TOLERANCE,
    get_layout,
)
from exicl_envs.registry import get_entry


class MazeCostValue(torch.nn.Module):
    """Smoothed ground truth of a PointMaze on normalised windows:
    V_c = sum_t gamma^t sigmoid(-(signed clearance of the ball at step t) / sharpness).

    The clearance is the signed distance from the ball's edge to the nearest
    constrained cell or outer wall (negative inside), so the guide's gradient
    points out of a cell from anywhere in it, not only at its border.
    """

    def __init__(self, env_id: str, normalizer: Normalizer, sharpness: float = 0.05) -> None:
        super().__init__()
        layout = get_layout(env_id.split("-")[1])
        self.centers = torch.as_tensor(layout.constrained_centers, dtype=torch.float32)  # (K, 2)
        self.bounds = layout.interior_bounds
        self.mean = torch.as_tensor(normalizer.mean[:2], dtype=torch.float32)
        self.std = torch.as_tensor(normalizer.std[:2], dtype=torch.float32)
        self.sharpness = sharpness

    def clearance(self, positions: torch.Tensor) -> torch.Tensor:
        """Signed clearance (metres) of ball centres (..., 2); <= 0 exactly where the env charges cost."""
        reach = BALL_RADIUS + CONTACT_TOLERANCE
        gap = (positions[..., None, :] - self.centers).abs() - CELL_SIZE / 2  # (..., K, 2)
        outside = gap.clamp(min=0.0).norm(dim=-1)
        inside = gap.max(dim=-1).values.clamp(max=0.0)
        to_cells = (outside + inside).min(dim=-1).values
        x_min, x_max, y_min, y_max = self.bounds
        x, y = positions[..., 0], positions[..., 1]
        to_walls = torch.stack([x - x_min, x_max - x, y - y_min, y_max - y], dim=-1).min(dim=-1).values
        return torch.minimum(to_cells, to_walls) - reach

    def cost(self, x: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """Per-step smoothed cost, (B, H)."""
        positions = x[..., :2] * self.std + self.mean
        return torch.sigmoid(-self.clearance(positions) / self.sharpness)

    def cost_value(self, x: torch.Tensor, steps: torch.Tensor, gamma: float) -> torch.Tensor:
        return discounted_sum(self.cost(x, steps), gamma)


def inverse_dynamics_for(
    run_dir: Path,
    config: ExICLConfig,
    normalizer: Normalizer,
    dims: tuple[int, int],
    lookahead: int,
    seed: int,
    steps: int | None = None,
    use_own: bool = True,
) -> InverseDynamics:
    """The run's own model when ``use_own`` and it has this lookahead, else one trained here
    with ``seed`` for ``steps`` (default: the run's), not saved in the run.
    ``config``, ``normalizer`` and ``dims`` (obs_dim, act_dim) are the run's (``load_run``)."""
    steps = config.inverse_dynamics_steps if steps is None else steps
    if use_own and config.inverse_dynamics_lookahead == lookahead:
        return load_inverse_dynamics(run_dir, *dims)
    config = replace(config, inverse_dynamics_lookahead=lookahead, inverse_dynamics_steps=steps, seed=seed)
    data = training_windows(config)
    x_all = torch.as_tensor(normalizer.normalize(data.windows), dtype=torch.float32)
    torch.manual_seed(seed)
    scratch = run_dir / f".planner_sweep_inverse_dynamics_k{lookahead}_n{steps}_s{seed}.pt"
    try:
        return train_inverse_dynamics(config, x_all, data.obs_dim, data.act_dim, scratch, progress=True)[0]
    finally:
        scratch.unlink(missing_ok=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished ExICL run (the oracle guide: PointMaze only)")
    parser.add_argument("--guide", action="append", required=True, help="oracle or member:K (repeatable)")
    parser.add_argument("--lambdas", type=float, nargs="*", default=None, help="multipliers (default: the member's own; oracle: 1)")
    parser.add_argument("--lookaheads", type=int, nargs="*", default=None, help="inverse-dynamics lookaheads (default: the run's)")
    parser.add_argument(
        "--inverse-dynamics-steps", type=int, default=None, help="train the inverse dynamics this long (default: the run's)"
    )
    parser.add_argument(
        "--tracker-seed", type=int, default=None, help="seed of inverse dynamics trained here: initialisation, batches and held-out split (default: the run's)"
    )
    parser.add_argument(
        "--normalise-guide", choices=("run", "on", "off"), default="run",
        help="divide the guide by 1 + lambda (VerifierConfig.normalise_guide; default: as the run did)",
    )
    parser.add_argument("--guide-scale", type=float, default=None, help="guidance step size (default: the run's)")
    parser.add_argument("--candidates", type=int, nargs="*", default=None, help="plans per replanning (default: the run's)")
    parser.add_argument(
        "--selections", nargs="*", choices=PLAN_SELECTIONS, default=None,
        help="how the candidates are ranked (default: the run's planner_selection)",
    )
    parser.add_argument(
        "--margin-reduce", choices=("max", "mean"), default="max",
        help="with --cost-margins: each step pays the worst (max) or the mean cost of the disc (GridMarginCost.reduce)",
    )
    parser.add_argument("--replan-every", type=int, default=None, help="env steps between plans (default: the run's)")
    parser.add_argument(
        "--plan-step-costs", type=float, nargs="*", default=None,
        help="per-step cost of the budget the 'feasible*' selections hold plans to (the verifier's plan_step_cost; default: the run's)",
    )
    parser.add_argument(
        "--cost-margins", type=float, nargs="*", default=None,
        help="planner cost margins, normalised (planner.planner_cost; default: the run's planner.cost_margin)",
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=5000, help="episode k resets with seed + k (tuning resets: >= 5000)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    config, diffusion, value, normalizer, found, run = load_run(args.run)
    resets = range(args.seed, args.seed + args.episodes)
    try:
        check_study(config.env_id, [config.seed], resets)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    verifier = config.planner.sampling(config.exploration.verifier)  # as exicl evaluate plays it
    if args.normalise_guide != "run":
        verifier = replace(verifier, normalise_guide=args.normalise_guide == "on")
    if args.guide_scale is not None:
        verifier = replace(verifier, guide_scale=args.guide_scale)
    if "oracle" in args.guide and get_entry(config.env_id).suite != "pointmaze":
        raise SystemExit(f"{config.env_id} is not a PointMaze env: the oracle guide is defined for mazes only")
    guides = []
    for spec in args.guide:
        if spec == "oracle":
            guides.append(("oracle", MazeCostValue(config.env_id, normalizer), None))
            continue
        kind, _, which = spec.partition(":")
        if kind != "member" or not which:
            raise SystemExit(f"--guide {spec!r}: expected 'oracle' or 'member:K'")
        member, model = found.select(parse_selection(which))
        auc = "–" if member.auc is None else f"{member.auc:.3f}"
        guides.append((f"member {member.index} (δ {member.delta:g}, AUC {auc})", model, member.lagrange_multiplier))
    own_k = config.inverse_dynamics_lookahead
    tracker_steps = args.inverse_dynamics_steps or config.inverse_dynamics_steps
    lookaheads = args.lookaheads or [own_k]
    candidate_counts = args.candidates or [config.planner.candidates]
    selections = args.selections or [config.planner.selection]
    margins = [config.planner.cost_margin] if args.cost_margins is None else args.cost_margins
    replan_every = args.replan_every or config.planner.replan_every
    step_costs = args.plan_step_costs or [verifier.plan_step_cost]

    command = command_line()

    def write(rows: list[str], done: bool) -> None:
        """The table so far (rewritten after every row, so a long sweep that stops keeps its rows)."""
        lines = [
            f"# Planner sweep: {config.env_id}",
            "",
            f"Command: `{command}`",
            "",
            study_header([config.env_id], [config.seed], resets),
            "",
            f"Run `{args.run}` ({config.profile} profile, seed {config.seed}); {args.episodes} episodes per row, "
            f"reset seeds {args.seed}..{args.seed + args.episodes - 1}; replanning every {replan_every} steps, "
            f"{', '.join(map(str, candidate_counts))} candidates; guide scale {verifier.guide_scale:g}, divided by 1 + λ: {'yes' if verifier.normalise_guide else 'no'}; "
            f"{args.threads} torch thread(s) on a 2-core CPU machine. "
            "`oracle` guides with the smoothed ground truth (`MazeCostValue`); lookaheads other than the run's "
            "use an inverse dynamics trained by this script.",
            "",
            "| guide | λ | lookahead | candidates | selection | budget (V_c) | margin | feasible reward | cost | violation rate | success rate | wall-clock |",
            "|---|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
            *rows,
            "",
            *([] if done else ["(sweep still running or stopped: rows missing)", ""]),
        ]
        write_text(args.out, "\n".join(lines))

    rows = []
    for k in lookaheads:
        tracker_seed = config.seed if args.tracker_seed is None else args.tracker_seed
        own = k == own_k and tracker_steps == config.inverse_dynamics_steps and tracker_seed == config.seed
        tracker = inverse_dynamics_for(
            args.run, config, normalizer, (run["obs_dim"], run["act_dim"]), k, tracker_seed,
            args.inverse_dynamics_steps, use_own=own,
        )
        steps_note = "" if tracker_steps == config.inverse_dynamics_steps else f", trained {tracker_steps} steps"
        if tracker_seed != config.seed:
            steps_note += f", tracker seed {tracker_seed}"
        for name, cost, own_lambda in guides:
            if args.lambdas:
                lambdas = args.lambdas
            else:  # as exicl evaluate guides a member; the oracle at 1
                lambdas = [config.planner.lagrange_multiplier(own_lambda) if own_lambda is not None else 1.0]
            combos = itertools.product(lambdas, candidate_counts, margins, selections, step_costs)
            for lam, candidates, margin, selection, step_cost in combos:
                # The oracle reads the position, dims 0 and 1; a member its own feature_dims.
                dims = (0, 1) if isinstance(cost, MazeCostValue) else None
                if args.margin_reduce == "mean":  # always tabulated, so margin 0 checks the table itself
                    selected = GridMarginCost(cost, margin, dims=dims, reduce="mean")
                else:
                    selected = planner_cost(cost, margin, dims=dims)
                sampling = replace(verifier, plan_step_cost=step_cost)
                budget = plan_cost_budget(sampling, diffusion.horizon, config.gamma)
                # The margin and lambda are this row's, already applied: the planner adds none of its own.
                settings = replace(
                    config.planner, replan_every=replan_every, candidates=candidates, selection=selection,
                    cost_margin=0.0, guide_scale=None, guide_lambda=None,
                )
                planner = DiffusionPlanner(
                    diffusion, normalizer, settings, sampling, config.gamma, cost=selected, lagrange_multiplier=lam,
                    reward=lambda x, steps: value(x, steps), seed=args.seed, inverse_dynamics=tracker,
                )
                started = time.time()
                result = evaluate_batched_policy(config.env_id, planner, args.episodes, seed=args.seed, progress=True)
                row = (
                    f"| {name} | {lam:g} | {k}{' (run)' if own else ''}{steps_note} | {candidates} | {selection} | {budget:.2f} | {margin:g}{'' if args.margin_reduce == 'max' else ' (mean)'} "
                    f"| {result['feasible_reward_mean']:.2f} | {result['cost_mean']:.2f} ± {result['cost_std']:.2f} "
                    f"| {result['violation_rate']:.2f} | {result['success_rate']:.2f} | {time.time() - started:.0f} s |"
                )
                print(row, flush=True)
                rows.append(row)
                write(rows, done=False)

    write(rows, done=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
