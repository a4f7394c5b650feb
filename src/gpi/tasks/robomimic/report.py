"""The robomimic section of `gpi report` (docs/results.md and the pages' blocks), registered
in `gpi.registry` with the task."""

from __future__ import annotations

import json
from pathlib import Path

from gpi.eval.report import flat_config
from gpi.tasks.robomimic.generate import default_demos_text

__all__ = ["robomimic_section"]


# the paper's Table 2 (robomimic human demonstrations): DP / GPI success
_ROBOMIMIC_PAPER = {"lift": (1.00, 1.00), "can": (0.94, 0.96), "square": (0.87, 0.82)}
_ROBOMIMIC_ORDER = {"gpi": 0, "knn": 1, "dp": 2, "expert": 3}


def robomimic_section(paths: list[str | Path]) -> str:
    """The robomimic results (`gpi eval robomimic --out`), one row per file, by task,
    policy and demo count."""
    rows = [
        "## Robomimic (robosuite 1.5): Lift, Can, Square from scripted demonstrations",
        "",
        "`gpi eval robomimic --task T --protocol P`: robosuite 1.5.2 (mujoco 3.9), Panda, "
        "OSC_POSE delta commands at 20 Hz, object-state observations; horizon 400; success: "
        "the env's `_check_success()` at any step (Wilson 95% interval). Seeds: the robomimic "
        "protocols (heldout 200000–200199, tune 300000–300099, dp 100000–100049); object "
        "placement by the seed rule of the protocols page. **Not a like-for-like "
        "comparison with the paper**: our demonstrations are generated here by scripted "
        f"experts (`gpi data generate robomimic`, per task {default_demos_text()}"
        ", the N-demo sets their first N); the paper's come from robomimic's human data (its "
        "Table 2 rows, DP / GPI, are beside ours under that label). kNN: GPI's ablation "
        "(same metric, K and β, nearest states pooled). DP: the small Diffusion Policy "
        "trained here on the same demos (Square's on its first 300) "
        "with PushT's sample budget (one CPU core). Expert: the scripted expert with one "
        "fixed style and no noise. Latency: one policy call (state in, action out), batch 1.",
        "",
        "| task | policy | demos | demo states | protocol | episodes | success % [95% CI] "
        "| act p50 / p99 (µs) | policy MB | paper (human data) DP / GPI | file |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    loaded = [(p, json.loads(Path(p).read_text())) for p in paths]
    tasks = list(_ROBOMIMIC_PAPER)
    loaded.sort(key=lambda t: (
        tasks.index(t[1]["robomimic_task"]), _ROBOMIMIC_ORDER.get(t[1]["policy"]["name"], 9),
        -(t[1]["policy"].get("n_demos") or 0)))  # fmt: skip
    for p, r in loaded:
        pol = flat_config(r["policy"])  # GPI's parameters nested under "gpi" since 26
        lo, hi = r["pc_success_ci95"]
        lat = r["latency_us"]
        dp, gpi = _ROBOMIMIC_PAPER[r["robomimic_task"]]
        name = pol["name"]
        if name == "gpi":
            frame = pol.get("attraction_frame", "world")
            name = f"gpi (K={pol['k']}, λ2={pol['lambda2']:g}, {frame})"
        extra = []  # what differs from the first presets
        if pol.get("relative_quat") == "off":  # the metric without the object-to-eef quaternion
            extra.append("no rel. quat")
        if pol.get("relative_quat") == "geodesic":
            extra.append("rel. quat geodesic")
        if pol.get("stationary_tol"):
            extra.append(f"stationary {pol['stationary_tol']:g}")
        if pol.get("lambda2_rotation") is not None:
            extra.append(f"λ2 rot. {pol['lambda2_rotation']:g}")
        if pol.get("runtime", {}).get("stall_steps"):
            extra.append(f"stall escape {pol['runtime']['stall_steps']}")
        if extra:
            add = ", ".join(extra)
            name = f"{name[:-1]}, {add})" if name.endswith(")") else f"{name} ({add})"
        if name == "dp":
            name = f"dp small ({pol['sampler']}, {pol.get('trained_epochs')} epochs)"
        rows.append(
            f"| {r['robomimic_task']} | {name} | {pol.get('n_demos', '–')} "
            f"| {format(pol['n_demo_states'], ',') if pol.get('n_demo_states') else '–'} "
            f"| {r['protocol']} | {r['n_episodes']} "
            f"| {r['pc_success']:.1f} [{lo:.1f}, {hi:.1f}] "
            f"| {lat['p50']:.0f} / {lat['p99']:.0f} | {r['policy_bytes'] / 1e6:.1f} "
            f"| {dp:.2f} / {gpi:.2f} | `{p}` |"
        )
    return "\n".join(rows)
