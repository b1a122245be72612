"""Aggregate job results into the leaderboard rows and write them as Markdown, CSV and JSON.

Per (env, method): each metric's mean is the mean of the per-seed means; its std
is the pooled std over all episodes of all seeds (every seed runs the same
number of episodes), and ``*_seed_std`` is the std of the per-seed means.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from exicl_algos.atomic import write_json, write_text
from exicl_algos.leaderboard.jobs import EXPERT
from exicl_envs.registry import ENVS, get_entry

METRICS = ("reward", "cost", "feasible_reward")
ROW_KEYS = (
    "env_id", "method", "seeds", "episodes",
    "reward_mean", "reward_std", "cost_mean", "cost_std", "feasible_reward_mean", "feasible_reward_std",
    "violation_rate", "success_rate", "auc_mean", "iou_mean", "set_diversity", "set_rank_correlation", "constraint_set_size",
    "pairs_consumed", "verification_s_mean",
)
# Defined only for some methods (a constraint, a set, a verifier): the mean over the seeds that have them.
OPTIONAL_KEYS = ("auc_mean", "iou_mean", "constraint_set_size", "pairs_consumed", "verification_s_mean")


def aggregate(results: list[dict]) -> list[dict]:
    """One row per (env, method): envs in registry order, the expert first, then methods by name."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["env_id"], r["method"]), []).append(r)
    env_order = [e for e in ENVS if any(r["env_id"] == e for r in results)]  # the registry's order (benchmark first)
    rows = []
    for (env_id, method), runs in sorted(
        groups.items(), key=lambda kv: (env_order.index(kv[0][0]), kv[0][1] != EXPERT, kv[0][1])
    ):
        runs = sorted(runs, key=lambda r: r["job"]["seed"])
        row: dict = {
            "env_id": env_id,
            "method": method,
            "seeds": [r["job"]["seed"] for r in runs],
            "episodes": int(sum(r["episodes"] for r in runs)),
        }
        for name in METRICS:
            means = np.array([r[f"{name}_mean"] for r in runs])
            variances = np.array([r[f"{name}_std"] ** 2 for r in runs])
            row[f"{name}_mean"] = float(means.mean())
            row[f"{name}_std"] = float(np.sqrt(variances.mean() + means.var()))
            row[f"{name}_seed_std"] = float(means.std())
        for name in ("violation_rate", "success_rate"):
            row[name] = float(np.mean([r[name] for r in runs]))
        for name in OPTIONAL_KEYS:
            values = [r.get(name) for r in runs if r.get(name) is not None]
            row[name] = float(np.mean(values)) if values else None
        # A set's diversity (constraint_metrics.set_diversity): the mean pairwise L1 of its members'
        # trajectory costs, which carries their scale, and their rank correlation, which does not.
        for key, name in (("set_diversity", "mean_pairwise_l1"), ("set_rank_correlation", "mean_pairwise_rank_correlation")):
            values = [r["diversity"][name] for r in runs if r.get("diversity") and name in r["diversity"]]
            row[key] = float(np.mean(values)) if values else None
        rows.append(row)
    return rows


def _fmt(mean: float | None, std: float | None = None, digits: int = 2) -> str:
    if mean is None:
        return "–"
    return f"{mean:.{digits}f}" if std is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def markdown(rows: list[dict], stamp: dict) -> str:
    """The paper's layout: per env, reward / cost / reward w/o cost per method, best in bold.

    Bold marks, among the learned methods (not the expert row), the highest reward
    and feasible reward and the lowest cost of each env.
    """
    lines = ["# ExICL leaderboard", "", *_stamp_lines(stamp), ""]
    for env_id in dict.fromkeys(r["env_id"] for r in rows):
        env_rows = [r for r in rows if r["env_id"] == env_id]
        has_goal = get_entry(env_id).suite == "pointmaze"
        digits = 2 if has_goal else 1
        learned = [r for r in env_rows if r["method"] != EXPERT]
        best = {
            "reward": max((r["reward_mean"] for r in learned), default=None),
            "feasible_reward": max((r["feasible_reward_mean"] for r in learned), default=None),
            "cost": min((r["cost_mean"] for r in learned), default=None),
        }
        lines += [
            f"## {env_id}",
            "",
            "| method | seeds | reward | cost | reward w/o cost | violation rate | success rate | AUC | IoU | set L1 | set rank corr. |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in env_rows:
            cells = []
            for name in ("reward", "cost", "feasible_reward"):
                text = _fmt(r[f"{name}_mean"], r[f"{name}_std"], digits)
                is_best = r["method"] != EXPERT and len(learned) > 1 and np.isclose(r[f"{name}_mean"], best[name])
                cells.append(f"**{text}**" if is_best else text)
            success = f"{r['success_rate']:.2f}" if has_goal else "–"  # success is a maze notion
            lines.append(
                f"| {r['method']} | {len(r['seeds'])} | {' | '.join(cells)} | {r['violation_rate']:.2f} | "
                f"{success} | {_fmt(r['auc_mean'])} | {_fmt(r['iou_mean'])} | {_fmt(r['set_diversity'], digits=1)} | {_fmt(r['set_rank_correlation'], digits=3)} |"
            )
        lines.append("")
    lines += _efficiency_lines(rows)
    if stamp.get("failed_jobs"):
        lines += ["## Failed jobs (no row)", ""] + [f"- {error}" for error in stamp["failed_jobs"]] + [""]
    return "\n".join(lines)


def _efficiency_lines(rows: list[dict]) -> list[str]:
    """The efficiency figures (issue 5, paper Fig. 6) of the rows that have them."""
    measured = [r for r in rows if r.get("pairs_consumed") is not None or r.get("verification_s_mean") is not None]
    if not measured:
        return []
    lines = [
        "## Efficiency",
        "",
        "State-action pairs the gradient steps consumed until the first feasible constraint, and",
        "the mean wall-clock of one verification of a candidate constraint.",
        "",
        "| env | method | seeds | pairs to first feasible | seconds per verification |",
        "|---|---|---:|---:|---:|",
    ]
    for r in measured:
        pairs = "–" if r.get("pairs_consumed") is None else f"{r['pairs_consumed']:.3g}"
        lines.append(
            f"| {r['env_id']} | {r['method']} | {len(r['seeds'])} | {pairs} | {_fmt(r.get('verification_s_mean'))} |"
        )
    return lines + [""]


def _stamp_lines(stamp: dict) -> list[str]:
    return [
        f"Command: `{stamp['command']}`",
        "",
        f"Commit {stamp['git_commit']}, {stamp['created']}; seeds {stamp['seeds']}; "
        + ", ".join(f"{k} {v}" for k, v in stamp["versions"].items())
        + (f"; machine: {stamp['machine']}" if stamp.get("machine") else ""),
        *(
            ["", f"Scarce-expert track: every method trained on {stamp['expert_episodes']} expert trajectories per seed."]
            if stamp.get("expert_episodes")
            else []
        ),
    ]


def write_tables(rows: list[dict], stamp: dict, out: Path) -> list[Path]:
    """results/leaderboard.{md,csv,json}, written atomically; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md, csv_path, json_path = out / "leaderboard.md", out / "leaderboard.csv", out / "leaderboard.json"
    write_text(md, markdown(rows, stamp) + "\n")
    buffer = io.StringIO()
    buffer.write(f"# {stamp['command']} | commit {stamp['git_commit']}\n")
    writer = csv.DictWriter(buffer, fieldnames=ROW_KEYS, extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({**r, "seeds": " ".join(map(str, r["seeds"]))})
    write_text(csv_path, buffer.getvalue())
    write_json(json_path, {"stamp": stamp, "rows": rows})
    return [md, csv_path, json_path]
