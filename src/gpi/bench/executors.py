"""The executors' benchmark: one study run on each executor and worker count.

A study of `points` points × `episodes` episodes (the lambdas grid's first
points, PushT, the study seeds) is run four ways on this machine: the local
executor with 1 worker (in process) and 2 (a process pool), and Ray with 1
and 2 CPUs (a local Ray, started for the run and stopped after). Rows:

* `wall_s`: the study's wall time;
* `speedup`: the 1-worker local wall time over this one; `per_worker` that
  divided by the workers (1.0: perfect scaling);
* `overhead_ms_per_episode`: CPU time beyond the in-process run, per episode:
  (wall × workers − wall of local/1) / episodes (worker start-up, each
  worker's policy build, moving results); Ray's start-up is counted;
* `identical`: every point's per-episode results equal the local/1 run's.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from gpi.bench.engine import format_table
from gpi.eval.study import Study, run_study
from gpi.tasks.pusht.studies import pusht_study

__all__ = ["run_executor_bench", "format_executor_rows"]

CONFIGS = [("local", 1), ("local", 2), ("ray", 1), ("ray", 2)]


def _bench_study(points: int, episodes: int) -> Study:

    s = pusht_study("lambdas", episodes=episodes)
    return Study(
        name="executor-bench",
        task=s.task,
        title=f"executor benchmark: {points} points × {episodes} episodes",
        xlabel=s.xlabel,
        points=s.points[:points],
    )


def run_executor_bench(points: int = 20, episodes: int = 50, configs=CONFIGS, log=print) -> dict:
    study = _bench_study(points, episodes)
    n_episodes = points * episodes
    rows, reference = [], None
    for executor, workers in configs:
        with tempfile.TemporaryDirectory(prefix="gpi-bench-exec-") as tmp:
            t0 = time.perf_counter()
            summary = run_study(
                study, tmp, progress=False, log=None, workers=workers, executor=executor
            )
            wall = time.perf_counter() - t0
            episodes_of = _per_episode(tmp, study)
        if executor == "ray":
            import ray

            ray.shutdown()  # the next Ray row starts its own, with its CPUs
        if reference is None:
            reference = {"wall_s": wall, "episodes": episodes_of}
        row = {
            "executor": executor,
            "workers": workers,
            "wall_s": wall,
            "speedup": reference["wall_s"] / wall,
            "per_worker": reference["wall_s"] / wall / workers,
            "overhead_ms_per_episode": 1e3 * (wall * workers - reference["wall_s"]) / n_episodes,
            "identical": episodes_of == reference["episodes"],
            "pc_success_mean": sum(r["pc_success"] for r in summary["points"]) / points,
        }
        rows.append(row)
        if log is not None:
            log(format_executor_rows([row], header=len(rows) == 1))
    return {
        "points": points,
        "episodes_per_point": episodes,
        "n_episodes": n_episodes,
        "reference": "local, 1 worker (in process)",
        "rows": rows,
    }


def _per_episode(folder: str, study: Study) -> dict:
    return {
        p.name: json.loads((Path(folder) / "points" / f"{p.name}.json").read_text())["per_episode"]
        for p in study.points
    }


EXECUTOR_COLUMNS = [
    ("executor", 8, "s", lambda r: r["executor"]),
    ("workers", 7, "d", lambda r: r["workers"]),
    ("wall s", 8, ".1f", lambda r: r["wall_s"]),
    ("speed-up", 8, ".2f", lambda r: r["speedup"]),
    ("per worker", 10, ".2f", lambda r: r["per_worker"]),
    ("overhead ms/ep", 14, ".1f", lambda r: r["overhead_ms_per_episode"]),
    ("identical", 9, "s", lambda r: "yes" if r["identical"] else "NO"),
]


def format_executor_rows(rows: list[dict], header: bool = True) -> str:
    return format_table(rows, EXECUTOR_COLUMNS, header=header)
