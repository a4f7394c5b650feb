"""Coordinate-descent sweep of a task's options on its `tune` seeds only.

From a start config, each axis (frame, projection, K, β, λ1, λ2, H,
weights, smoothing, noise, ...) is tried over its values with the others
held; the best value (pc_success, then avg_max_reward where the task has a
reward) is kept before the next axis. Every run is recorded, so the choice
can be audited. A task enters through a `SweepTask`: how its config is
built, changed and put in the runner's spec; each task keeps its own (its
`tune` module: gpi.tasks.pusht.tune, gpi.tasks.robomimic.tune, gpi.tasks.aloha.tune).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpi.eval.harness import evaluate
from gpi.io import write_json, write_text

__all__ = ["SweepTask", "dataclass_sweep_task", "sweep", "score", "sweep_markdown"]


def score(result: dict) -> tuple[float, float]:
    reward = result.get("avg_max_reward")
    return (result["pc_success"], -1.0 if reward is None else reward)


@dataclass(frozen=True)
class SweepTask:
    """What the sweep needs of a task: its runner's name, its configs (`default()`,
    `from_dict`, `replace(cfg, **changes)`, `to_dict`), the spec a config runs
    under, and how its changes against the default are shown."""

    task: str
    title: str
    default: Callable[[], Any]
    from_dict: Callable[[dict], Any]
    replace: Callable[..., Any]
    to_dict: Callable[[Any], dict]
    spec: Callable[[Any], dict]
    changes: Callable[[Any], dict]
    protocol_seeds: tuple[int, int]  # the task's tune protocol
    forbidden: tuple[int, int]  # seeds never tuned on (e.g. the demos' own states)
    max_steps: int = 300
    criterion: str = "pc_success, then avg_max_reward"


def dataclass_sweep_task(
    task: str,
    title: str,
    config_cls,
    spec: dict,
    max_steps: int,
    protocol_seeds: tuple[int, int],
    forbidden: tuple[int, int],
    criterion: str = "pc_success, then avg_max_reward",
) -> SweepTask:
    """The `SweepTask` of a task whose runner takes `{**spec, "config": fields}` and
    whose configuration is a `gpi.control.TaskConfig` `config_cls` (every task's)."""
    return SweepTask(
        task=task,
        title=title,
        default=config_cls,
        from_dict=config_cls.from_dict,
        replace=lambda cfg, **v: cfg.replace(**v),
        # records keep every field flat (k, horizon, … beside the task's own)
        to_dict=lambda cfg: cfg.flat(),
        spec=lambda cfg: {**spec, "config": cfg.to_dict()},
        changes=lambda cfg: cfg.changes(),
        max_steps=max_steps,
        protocol_seeds=protocol_seeds,
        forbidden=forbidden,
        criterion=criterion,
    )


def _key(task: SweepTask, cfg) -> str:
    return json.dumps(task.to_dict(cfg), sort_keys=True)


def sweep(
    task: SweepTask,
    out: str | Path,
    start=None,
    axes: list[tuple[str, list[dict]]] | None = None,
    seeds: tuple[int, int] | None = None,
    workers: int | None = None,
    max_steps: int | None = None,
    resume: bool = False,
    log=print,
    spec_extra: dict | None = None,
) -> dict:
    """Run the sweep; write `out` (JSON: every run and the chosen config) after each axis.

    `resume`: reuse the runs already in `out` (not run again) and start from
    its chosen config (unless `start` is given). `spec_extra`: more runner spec
    for every run (e.g. extra_demos), recorded.
    """
    if not axes:
        raise ValueError("axes: a sweep needs at least one (name, values) axis")
    spec_extra = dict(spec_extra or {})
    seeds = seeds or task.protocol_seeds
    max_steps = task.max_steps if max_steps is None else max_steps
    lo, hi = task.forbidden
    if seeds[0] < hi and lo < seeds[1]:
        raise ValueError(f"seeds: never tune on seeds {lo}..{hi - 1} (the demos' initial states)")
    runs: list[dict] = []
    done: dict[str, dict] = {}
    if resume and Path(out).is_file():
        old = json.loads(Path(out).read_text())
        if tuple(old["seeds"]) != tuple(seeds):
            raise ValueError(f"{out}: recorded on seeds {old['seeds']}, not {list(seeds)}")
        if old.get("spec_extra", {}) != spec_extra:
            raise ValueError(f"{out}: recorded with other demos ({old.get('spec_extra', {})})")
        runs = old["runs"]
        done = {_key(task, task.from_dict(r["config"])): r for r in runs}
        start = start or task.from_dict(old["chosen"])
    best = start or task.default()

    def run(cfg, axis: str) -> dict:
        k = _key(task, cfg)
        if k not in done:
            r = evaluate(
                task.task,
                {**task.spec(cfg), **spec_extra},
                seeds,
                protocol="tune",
                max_steps=max_steps,
                workers=workers,
                progress=False,
            )
            done[k] = {
                "axis": axis,
                "config": task.to_dict(cfg),
                "avg_max_reward": r["avg_max_reward"],
                "avg_max_reward_ci95": r["avg_max_reward_ci95"],
                "pc_success": r["pc_success"],
                "pc_success_ci95": r["pc_success_ci95"],
                "latency_p50_us": r["latency_us"]["p50"],
                "wall_s": r["wall_s"],
            }
            runs.append(done[k])
            reward = r["avg_max_reward"]
            log(
                f"{axis:>14} {json.dumps(task.changes(cfg))}: success {r['pc_success']:.0f}%"
                + ("" if reward is None else f" reward {reward:.3f}")
                + f" ({r['wall_s']:.0f} s)"
            )
        return done[k]

    for axis, values in axes:
        scored = []
        for v in values:
            cfg = task.replace(best, **v)
            # on a tie the incumbent stays: a value that changes nothing is not chosen
            scored.append(((*score(run(cfg, axis)), cfg == best), cfg))
        best = max(scored, key=lambda t: t[0])[1]
        record = {
            "seeds": list(seeds),
            "protocol": "tune",
            "runs": runs,
            "chosen": task.to_dict(best),
            "criterion": task.criterion,
            "spec_extra": spec_extra,
        }
        write_json(out, record)
        write_text(Path(out).with_suffix(".md"), sweep_markdown(record, task))
    return {"runs": runs, "chosen": task.to_dict(best)}


def sweep_markdown(record: dict, task: SweepTask) -> str:
    """The sweep as a table: one row per run, in order, with what it changed."""
    a, b = record["seeds"]
    rewards = any(r["avg_max_reward"] is not None for r in record["runs"])
    lines = [
        f"# {task.title} sweep on the tune seeds {a}–{b - 1}",
        "",
        f"Coordinate descent (`gpi sweep {task.task}`): each axis is tried with the others "
        "held at the",
        f"best so far; criterion: {record['criterion']}. Changes are relative to the",
        "`default` preset. 95% intervals: Wilson (success), bootstrap (reward).",
        "",
    ]
    if rewards:
        lines += [
            "| # | axis | change vs default | pc_success | avg_max_reward | latency p50 (µs) |",
            "|---|---|---|---|---|---|",
        ]
    else:
        lines += [
            "| # | axis | change vs default | pc_success | latency p50 (µs) |",
            "|---|---|---|---|---|",
        ]
    for i, r in enumerate(record["runs"]):
        cfg = task.from_dict(r["config"])
        slo, shi = r["pc_success_ci95"]
        row = (
            f"| {i} | {r['axis']} | `{json.dumps(task.changes(cfg))}` "
            f"| {r['pc_success']:.0f} [{slo:.0f}, {shi:.0f}] "
        )
        if rewards:
            lo, hi = r["avg_max_reward_ci95"]
            row += f"| {r['avg_max_reward']:.3f} [{lo:.3f}, {hi:.3f}] "
        lat = r["latency_p50_us"]  # None: no policy query was timed (a long horizon)
        lines.append(row + ("| – |" if lat is None else f"| {lat:.0f} |"))
    chosen = json.dumps(task.changes(task.from_dict(record["chosen"])))
    lines += ["", f"Chosen: `{chosen}`", ""]
    return "\n".join(lines)
