"""The adroit section of `gpi report` (docs/results.md and the pages' blocks), registered
in `gpi.registry` with the task."""

from __future__ import annotations

import json
from pathlib import Path

from gpi.eval.report import flat_config

__all__ = ["adroit_section"]


_ADROIT_PAPER = {
    "door": (1.00, 1.00),
    "pen": (0.89, 0.95),
    "hammer": (0.83, 0.88),
    "relocate": (0.91, 0.91),
}


def adroit_section(paths: list[str | Path]) -> str:
    """The Adroit results (`gpi eval adroit --out`), one row per file."""
    rows = [
        "## Adroit hand: GPI from expert demonstrations",
        "",
        "`gpi eval adroit --task T --n-demos N --seeds 1000000:1000100`: gymnasium-robotics "
        "`AdroitHand{Door,Pen,Hammer,Relocate}-v1`, 200 steps per episode, env seeds "
        "1000000–1000099 (the demonstrations come from env seeds 0, 1, …: no overlap). "
        'Success: the env\'s `info["success"]` at any step (Wilson 95% interval); strict: '
        "on more than 25 steps (20 for Pen), the original environments' rule. Demonstrations: "
        "the shipped DAPG expert run with D4RL's sampled actions, successful episodes kept "
        "(`gpi data generate adroit`); the N-demo sets are the first N of one generation. "
        "Latency: one `act` call (observation in, action out), batch 1. Paper (Table 2, 5,000 "
        "demos): DP / GPI success.",
        "",
        "| task | policy | demos | demo states | episodes | success % [95% CI] | strict % "
        "| act p50 / p99 (µs) | policy MB | paper DP / GPI | file |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in paths:
        r = json.loads(Path(p).read_text())
        pol = r["policy"]
        lo, hi = r["pc_success_ci95"]
        lat = r["latency_us"]
        dp, gpi = _ADROIT_PAPER[r["adroit_task"]]
        name = pol["name"]
        if name == "gpi":  # the record flat (older files) or nested (`gpi`)
            cfg = flat_config(pol)
            rt = cfg.get("runtime") or cfg
            h, rate = rt.get("horizon", 1), rt.get("plan_rate", 1.0)
            extra = "" if h == 1 else f", β={cfg['beta']:g}, H={h}"
            extra += "" if rate == 1.0 else f" ×{rate:g}"
            name = f"gpi (K={cfg['k']}, λ2={cfg['lambda2']:g}{extra})"
        rows.append(
            f"| {r['adroit_task']} | {name} | {pol.get('n_demos', '–')}"
            f"{' human' if 'human' in str(pol.get('demos', '')) else ''} "
            f"| {pol.get('n_demo_states', 0):,} | {r['n_episodes']} "
            f"| {r['pc_success']:.0f} [{lo:.0f}, {hi:.0f}] | {r['pc_success_strict']:.0f} "
            f"| {lat['p50']:.0f} / {lat['p99']:.0f} | {r['policy_bytes'] / 1e6:.1f} "
            f"| {dp:.2f} / {gpi:.2f} | `{p}` |"
        )
    return "\n".join(rows)
