"""The maze section of `gpi report` (docs/results.md and the pages' blocks), registered
in `gpi.registry` with the task."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["maze_section"]


def maze_section(paths: list[str | Path]) -> str:
    """The maze results (`gpi eval maze --out`), one row per file."""
    rows = [
        "## 2D maze (PointMaze): a demonstration suffix, followed by GPI",
        "",
        "`gpi eval maze --maze M --seeds 0:100 [--perturb]`: start/goal pairs from each "
        "seed over free cells, the plan chosen by the paper's cost over every demo state, "
        'followed closed loop; success is the env\'s `info["success"]` within its step '
        "limit (Wilson 95% interval). Demonstrations: the cached default set of the D4RL-style "
        "demonstrator (umaze 3,000 legs, medium 1,500, large 3,000; seed 0), and D4RL's size "
        "(1M steps, `--paper-scale`) where the demo steps say so.",
        "",
        "| maze | follow | perturb | pairs | success % [95% CI] | steps to goal (mean) "
        "| plan p50 (ms) | control p50 (µs/step) | demo steps | file |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in paths:
        r = json.loads(Path(p).read_text())
        lo, hi = r["pc_success_ci95"]
        pol = r["policy"]
        steps = r["steps_to_goal_mean"]
        perturb = "yes" if pol["perturb"] else "no"
        rows.append(
            f"| {r['task'].removeprefix('maze-')} | {pol['follow']} | {perturb} "
            f"| {r['n_episodes']} | {r['pc_success']:.1f} [{lo:.1f}, {hi:.1f}] "
            f"| {'–' if steps is None else f'{steps:.0f}'} | {r['plan_ms']['p50']:.2f} "
            f"| {r['latency_us']['p50']:.0f} | {pol['n_demo_states']:,} | `{p}` |"
        )
    return "\n".join(rows)


# The paper's Table 2 (5,000 demonstrations per task), success rates.
