"""`gpi tune --data D --spec S --env ENV_ID`: the one sweep (`gpi.eval.sweep`) for a
declared task.

Coordinate descent on the tune seeds from the declaration: GPI's parameters (k, β,
λ1, λ2), the runtime's (suppression, horizon), stop_at_end, each metric term's
weight, and the frame (the declared object frame against the world's). Each
candidate is fitted on the dataset in the worker and played in the env through the
one episode loop (`gpi.eval.gym_env.DeclaredEpisodeRunner`); the best (success, then
average max reward) is kept before the next axis. The result is the tuned
declaration (TOML) and the record of every run (JSON and a Markdown table beside it).
"""

from __future__ import annotations

import math
from pathlib import Path

from gpi.eval.gym_env import env_protocols
from gpi.eval.sweep import SweepTask, sweep
from gpi.registry import TASKS, task_for_env
from gpi.spec import SpecError, TaskSpec

__all__ = ["changed_fields", "declared_sweep_task", "default_axes", "spec_changes",
           "tune_declared"]  # fmt: skip

_WEIGHT = "weight:"  # an axis key naming a metric term's weight by its label


def spec_changes(spec: TaskSpec, **changes) -> TaskSpec:
    """`spec` with changes: GPI's and the runtime's fields flat (k, horizon, …),
    stop_at_end, frame (a table, or "world"), and "weight:LABEL" (a metric term's
    weight, by its label: the part, or part.coords)."""
    weights = {k[len(_WEIGHT) :]: changes.pop(k) for k in list(changes) if k.startswith(_WEIGHT)}
    if "frame" in changes and isinstance(changes["frame"], str):
        changes["frame"] = {"kind": changes["frame"]}
    if weights:
        terms = [t.to_dict() for t in spec.metric]
        labels = [t.label for t in spec.metric]
        for label, w in weights.items():
            if label not in labels:
                raise SpecError(f"{_WEIGHT}{label}: no metric term of that label ({labels})")
            terms[labels.index(label)]["weight"] = w
        changes["metric"] = terms
    return spec.replace(**changes) if changes else spec


def _flat(spec: TaskSpec) -> dict:
    g = spec.gpi.to_dict()
    runtime = g.pop("runtime")
    out = {**g, **runtime, "stop_at_end": spec.stop_at_end, "frame": spec.frame.kind}
    out.update({f"{_WEIGHT}{t.label}": t.weight for t in spec.metric})
    return out


def changed_fields(base: TaskSpec, spec: TaskSpec) -> dict:
    """The fields (flat, as the axes name them) where `spec` differs from `base`."""
    base_flat = _flat(base)
    return {k: v for k, v in _flat(spec).items()
            if not (isinstance(v, float) and math.isclose(v, base_flat.get(k, math.nan))
                    or v == base_flat.get(k))}  # fmt: skip


def default_axes(spec: TaskSpec) -> list[tuple[str, list[dict]]]:
    """The axes tried, in order, around the declaration's own values."""
    g = spec.gpi

    def around(v: float, factors) -> list[float]:
        return sorted({float(f"{v * f:.6g}") for f in factors})

    axes: list[tuple[str, list[dict]]] = []
    if spec.frame.kind == "object":
        axes.append(("frame", [{"frame": spec.frame.to_dict()}, {"frame": "world"}]))
    axes += [
        ("k", [{"k": k} for k in sorted({1, 2, 3, 5, 8} | {g.k})]),
        ("beta", [{"beta": b} for b in around(g.beta, (0.1, 0.3, 1, 3, 10))]),
        ("lambda1", [{"lambda1": v} for v in around(g.lambda1, (0.5, 1, 1.5, 2))]),
        ("lambda2", [{"lambda2": v} for v in sorted({0.25, 0.5, 1.0, 1.5, 1.9, g.lambda2})]),
    ]
    for t in spec.metric:
        axes.append((f"w {t.label}", [{f"{_WEIGHT}{t.label}": w}
                                      for w in around(t.weight, (0.5, 1, 2, 4))]))  # fmt: skip
    axes += [
        (
            "suppress",
            [{"suppress_steps": m} for m in sorted({0, 1, 2, 4, g.runtime.suppress_steps})],
        ),  # fmt: skip
        ("horizon", [{"horizon": h} for h in sorted({1, 2, 4, g.runtime.horizon})]),
        ("stop_at_end", [{"stop_at_end": v} for v in (True, False)]),
    ]
    return axes


def declared_sweep_task(data: str, base: TaskSpec, env_id: str, seeds=None) -> SweepTask:
    """The `SweepTask` of a declared task: candidates are declarations, run on `env_id`
    through the "env" runner (fitted on `data` in each worker)."""
    protocols = env_protocols(env_id, base.env.protocols)
    tune = protocols.get("tune")
    if tune is None and seeds is None:
        raise ValueError(f"env {env_id}: its task has no tune protocol; give --seeds A:B")
    task = TASKS.get(base.env.protocols) if base.env.protocols else task_for_env(env_id)
    forbidden = (task.demo_seed_range() if task is not None else None) or (0, 0)
    reset = tune.reset if tune is not None else "env"

    return SweepTask(
        task="env",
        title=f"{base.name} ({env_id})",
        default=lambda: base,
        from_dict=TaskSpec.from_dict,
        replace=spec_changes,
        to_dict=lambda s: s.to_dict(),
        spec=lambda s: {
            "data": str(data),
            "spec": s.to_dict(),
            "env_id": env_id,
            "reset": reset,
            "protocols": base.env.protocols,
        },  # fmt: skip
        changes=lambda spec: changed_fields(base, spec),
        protocol_seeds=tuple(tune.seeds) if tune is not None else tuple(seeds),
        forbidden=forbidden,
        max_steps=base.env.max_steps or (tune.max_steps if tune is not None else 300),
    )


def tune_declared(
    data: str,
    spec: TaskSpec,
    env_id: str,
    out: str | Path,
    record: str | Path | None = None,
    seeds: tuple[int, int] | None = None,
    axes: list | None = None,
    workers: int | None = None,
    log=print,
) -> TaskSpec:
    """Sweep `spec` on `env_id`'s tune seeds; write the tuned declaration to `out` (TOML)
    and every run to `record` (default: OUT.sweep.json, with its .md)."""
    task = declared_sweep_task(data, spec, env_id, seeds)
    record = Path(record) if record is not None else Path(out).with_suffix(".sweep.json")
    result = sweep(task, record, axes=axes or default_axes(spec), seeds=seeds, workers=workers,
                   log=log)  # fmt: skip
    tuned = TaskSpec.from_dict(result["chosen"])
    tuned.save(out)
    return tuned
