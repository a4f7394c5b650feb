"""The aloha section of `gpi report` (docs/results.md and the pages' blocks), registered
in `gpi.registry` with the task."""

from __future__ import annotations

import json
from pathlib import Path

from gpi.eval.report import flat_config

__all__ = ["aloha_section"]


# ALOHA's sub-stages (protocols.md), and ACT's Table I rates for them (its sim tasks,
# scripted data, 50 episodes)
_ALOHA_STAGES = {
    "transfer-cube": ("touched", "lifted", "transferred"),
    "insertion": ("grasped", "contact", "inserted"),
}
_ACT_TABLE_I = {"transfer-cube": (97, 90, 86), "insertion": (93, 90, 32)}


def _aloha_label(r: dict) -> str:
    pol = flat_config(r["policy"])
    enc = (pol.get("encoder") or {}).get("kind")
    if pol.get("obs") == "pixels" or enc:
        what = {"segment": "pixels, segment encoder", "aloha_action": "pixels, action CNN"}
        return what.get(enc, f"pixels ({enc})")
    # files written before the frame option (the joint frame) or the nested runtime
    h = (pol.get("runtime") or {}).get("horizon", pol.get("horizon"))
    return f"state, {pol.get('frame') or 'joints'} frame, H = {h}"


def aloha_section(paths: list[str | Path]) -> str:
    """The ALOHA results (`gpi eval aloha --out`): per task, ACT's Table I, then one row
    per file (by observation, frame, horizon, demo count) with the sub-stage rates."""
    rows = [
        "## Bimanual ALOHA in simulation (gym-aloha)",
        "",
        "`gpi eval aloha --task T --protocol heldout`: gym-aloha 0.1.5, 400 steps, seeds "
        "200000–200049; success: reward 4 at any step; stages: the episode's maximum step "
        "reward (protocols.md), each with a Wilson 95% interval. Demos: scripted, generated "
        "on the reserved seeds from 12,000,000. ACT's Table I (its own scripted data) is "
        "the anchor. Latency: one policy call, batch 1.",
    ]
    loaded = [(p, json.loads(Path(p).read_text())) for p in paths]
    for task, stages in _ALOHA_STAGES.items():
        mine = [(p, r) for p, r in loaded if r.get("aloha_task") == task]
        if not mine:
            continue
        mine.sort(key=lambda t: (_aloha_label(t[1]), t[1]["policy"].get("n_demos") or 0))
        rows += [
            "",
            f"| {task} | demos | demo states | episodes | success % [95% CI] | "
            + " | ".join(f"{s} %" for s in stages)
            + " | avg max reward / 4 | act p50 / p99 (µs) | file |",
            "|---|---|---|---|---|" + "---|" * len(stages) + "---|---|---|",
            f"| ACT, Table I | 50 | – | – | {_ACT_TABLE_I[task][-1]} | "
            + " | ".join(str(v) for v in _ACT_TABLE_I[task])
            + " | – | – | |",
        ]
        for p, r in mine:
            pol = r["policy"]
            lo, hi = r["pc_success_ci95"]
            stage = " | ".join(
                "{:.0f} [{:.0f}, {:.0f}]".format(r[f"pc_success_{s}"], *r[f"pc_success_{s}_ci95"])
                if f"pc_success_{s}" in r else "–"
                for s in stages
            )  # fmt: skip
            lat = r["latency_us"]
            n_states = pol.get("n_demo_states")
            rows.append(
                f"| GPI {_aloha_label(r)} | {pol.get('n_demos') or '–'} "
                f"| {format(n_states, ',') if n_states else '–'} | {r['n_episodes']} "
                f"| {r['pc_success']:.1f} [{lo:.1f}, {hi:.1f}] | {stage} "
                f"| {r['avg_max_reward']:.3f} | {lat['p50']:.0f} / {lat['p99']:.0f} | `{p}` |"
            )
    return "\n".join(rows)
