"""The card of an expert: how it was trained and how it scores."""

from __future__ import annotations

import json
import os
from pathlib import Path

from exicl_algos.experts.train import PROGRESS_FILE
from exicl_envs.registry import get_entry

EVALUATION_FILE = "evaluation.json"


def write_card(directory: Path) -> Path:
    """(Re)write ``card.md`` in an expert directory from its training and evaluation records."""
    training = json.loads((directory / PROGRESS_FILE).read_text())
    evaluation = json.loads((directory / EVALUATION_FILE).read_text()) if (directory / EVALUATION_FILE).is_file() else None
    config = training["config"]
    lines = [
        f"# PPO-Lagrangian expert: `{config['env_id']}`",
        "",
        f"- Trained with: `{training.get('command') or 'exicl experts train --env ' + config['env_id']}`",
        f"- Seed {config['seed']}, {training['timesteps']:,} environment steps, "
        f"{training['wall_clock_s'] / 60:.1f} min wall-clock, final lambda {training['lagrange_multiplier']:.3f}, "
        f"cost limit {config['cost_limit']:g} per episode.",
        f"- Files: `model.zip` (SB3 `PPOLagrangian`){', `vecnormalize.pkl` (observation statistics)' if config['normalize_obs'] else ''}"
        f"{', `policy.json` (its residual base)' if config.get('residual_base') else ''}.",
    ]
    if config.get("residual_base"):
        lines.append(
            f"- Residual expert: it acts `clip(base(obs) + policy mean)` with the scripted base "
            f"`{config['residual_base']}` (`exicl_algos/experts/residual.py`)."
        )
    lines.append("")
    if evaluation:
        # Only highway reports crashes (info["crashed"]); older evaluations lack the rate.
        crash_head, crash_rule, crash_cell = ("", "", "")
        if "crash_rate" in evaluation and get_entry(config["env_id"]).suite == "highway":
            crash_head, crash_rule, crash_cell = (" crash rate |", "---:|", f" {evaluation['crash_rate']:.2f} |")
        lines += [
            f"## Evaluation (`{evaluation['command']}`)",
            "",
            f"{evaluation['episodes']} episodes, seeds {evaluation['seed']}..{evaluation['seed'] + evaluation['episodes'] - 1}, "
            f"action noise {evaluation['action_noise']:g}, deterministic policy mean.",
            "",
            "| reward | cost | feasible reward | violation rate | success rate | length |" + crash_head,
            "|---:|---:|---:|---:|---:|---:|" + crash_rule,
            f"| {evaluation['reward_mean']:.2f} ± {evaluation['reward_std']:.2f} "
            f"| {evaluation['cost_mean']:.2f} ± {evaluation['cost_std']:.2f} "
            f"| {evaluation['feasible_reward_mean']:.2f} ± {evaluation['feasible_reward_std']:.2f} "
            f"| {evaluation['violation_rate']:.2f} | {evaluation['success_rate']:.2f} "
            f"| {evaluation['length_mean']:.0f} |" + crash_cell,
            "",
        ]
    lines += ["## Config", "", "```json", json.dumps(config, indent=2), "```", ""]
    card = directory / "card.md"
    tmp = card.with_name(".card.md.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, card)
    return card
