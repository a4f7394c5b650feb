"""Per-step latency and memory of the arm policies at 50, 100 and 300 demonstrations.

Queries are demo states with noise (a few mm, a few degrees): where a rollout's
states lie. One process, batch 1, the policy call alone (state in, 7-D action
out), after warm-up calls (the compiled kernels).
"""

from __future__ import annotations

import os
import platform

import numpy as np

from gpi.bench.engine import format_table, timeit_us
from gpi.tasks.robomimic.policy import ARM_PRESETS, ArmGPI, ArmKNN
from gpi.tasks.robomimic.runner import load_arm_demos

__all__ = ["run_robomimic_bench", "format_robomimic_rows", "SIZES"]

SIZES = (50, 100, 300)


def _queries(demos, n: int, seed: int = 0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    X = np.concatenate(demos.observations)
    X = X[rng.choice(len(X), n)].copy()
    X[:, :3] += rng.normal(0, 0.005, (n, 3))
    tilt = Rotation.from_rotvec(rng.normal(0, 0.05, (n, 3)))
    X[:, 3:7] = (tilt * Rotation.from_quat(X[:, 3:7])).as_quat()
    return X


def run_robomimic_bench(
    files: dict[str, str], calls: int = 500, sizes: tuple[int, ...] = SIZES, log=print
) -> dict:
    """`files`: task → robomimic HDF5 (300 demos or more); rows per task, size, policy."""

    rows = []
    for task, path in files.items():
        for n in sizes:
            demos, _ = load_arm_demos(task, path, n)
            X = _queries(demos, calls)
            for name, cls in (("gpi", ArmGPI), ("knn", ArmKNN)):
                policy = cls(task, ARM_PRESETS[task]).fit(demos)
                t = timeit_us(policy.act, [(x,) for x in X], warmup=10)
                row = {
                    "task": task,
                    "policy": name,
                    "n_demos": n,
                    "n_states": demos.n_steps,
                    "act_p50_us": t["p50"],
                    "act_p99_us": t["p99"],
                    "policy_bytes": int(policy.nbytes),
                    # kNN: numpy distances to every demo state (no index)
                    "backend": getattr(policy.policy_, "backend_", "numpy"),
                }
                rows.append(row)
                log(format_robomimic_rows([row], header=len(rows) == 1))
    return {
        "benchmark": "robomimic latency and memory (protocols.md: latency, batch 1)",
        "machine": f"{platform.platform()}, {os.cpu_count()} cores, one process",
        "calls": calls,
        "presets": {t: ARM_PRESETS[t].to_dict() for t in files},
        "rows": rows,
    }


COLUMNS = [
    ("task", 7, "s", lambda r: r["task"]),
    ("policy", 6, "s", lambda r: r["policy"]),
    ("demos", 6, "d", lambda r: r["n_demos"]),
    ("states", 7, "d", lambda r: r["n_states"]),
    ("backend", 8, "s", lambda r: r["backend"]),
    ("p50 µs", 8, ".0f", lambda r: r["act_p50_us"]),
    ("p99 µs", 8, ".0f", lambda r: r["act_p99_us"]),
    ("MB", 6, ".1f", lambda r: r["policy_bytes"] / 1e6),
]


def format_robomimic_rows(rows: list[dict], header: bool = True) -> str:
    return format_table(rows, COLUMNS, header)
