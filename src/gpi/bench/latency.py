"""Latency and memory benchmark (protocols.md "Latency and memory"): a table and JSON.

Backends: numpy (reference), tree, ann (with hnswlib), brute and blocks
(with numba). Rows: for each backend, the full PushT step (observation in, env action out,
through the adapter), the core `act`, and the search alone, on the real
demos (25,650 states) at batch 1; `act_batch` per query at batch 1/64/1024;
synthetic demo sets of 250k and 1M states (10M with --large); the memory the
policy holds and its build time. Timings are wall time per call after a
warm-up, p50/p99 in µs; compare ratios within one run.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from gpi.bench.engine import format_table
from gpi.bench.engine import timeit_us as _timeit
from gpi.data.pusht import load_extra_pusht_demos, load_pusht_lowdim
from gpi.search import numba_available
from gpi.tasks.pusht import (
    PUSHT_PRESETS,
    PushTAdapter,
    PushTController,
    add_pusht_demos,
    build_pusht_policy,
)

__all__ = ["run_latency_bench", "format_rows"]


def _synthetic(n_states: int, T: int = 125, seed: int = 0):
    """PushT-like random-walk demos: n_states / T episodes of 5-D states."""
    rng = np.random.default_rng(seed)
    E = max(1, n_states // T)
    states, targets = [], []
    for _ in range(E):
        s = np.empty((T, 5))
        s[0] = np.r_[rng.uniform(50, 450, 4), rng.uniform(0, 2 * np.pi)]
        steps = np.c_[
            rng.normal(0, 6, (T - 1, 2)), rng.normal(0, 1.5, (T - 1, 2)), rng.normal(0, 0.03, T - 1)
        ]
        s[1:] = s[0] + np.cumsum(steps, axis=0)
        s[:, :4] = np.clip(s[:, :4], 0, 512)
        s[:, 4] = np.mod(s[:, 4], 2 * np.pi)
        states.append(s)
        targets.append(s[:, :2] + rng.normal(0, 15, (T, 2)))
    return states, targets


def _queries(states: list[np.ndarray], n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    flat = np.concatenate(states)
    q = flat[rng.integers(0, len(flat), n)].copy()
    q[:, :4] += rng.normal(0, 5, (n, 4))
    return q


def run_latency_bench(
    large: bool = False,
    calls: int = 200,
    log=print,
    extra_demos: list[str] | tuple[str, ...] = (),
    synthetic: bool = True,
    backends: list[str] | None = None,
    extra_episodes: int | None = None,
) -> dict:
    """Measure every row; returns {"rows": [...], "machine": {...}}.

    `extra_demos`: also the PushT demos with these files added (`gpi data generate
    pusht`; fitted on the human demos, then `add`ed, as `--extra-demos` does);
    `extra_episodes`: their first N episodes only; `synthetic=False` leaves out the
    synthetic sets; `backends`: only these."""
    try:
        import hnswlib  # noqa: F401

        has_ann = True
    except ImportError:
        has_ann = False
    available = ["numpy", "tree"] + (["ann"] if has_ann else [])
    available += ["brute", "blocks"] if numba_available() else []
    if backends is None:
        backends = available
    unknown = [b for b in backends if b not in available]
    if unknown:
        raise ValueError(f"backends: {unknown} not available here; expected some of {available}")
    cfg = PUSHT_PRESETS["tuned"]
    ad = PushTAdapter(cfg.frame)
    rows = []

    def recall(policy, reference, feats) -> float:
        """Mean fraction of the reference's top-K demos found (measured, not assumed)."""
        got, want = policy.search(feats)[0], reference.search(feats)[0]
        return float(np.mean([len(set(g) & set(w)) / len(w) for g, w in zip(got, want)]))

    def add(backend, n_states, batch, what, lat, policy, build_s):
        row = {
            "backend": backend,
            "n_states": n_states,
            "batch": batch,
            "what": what,
            "projection": cfg.gpi.projection,
            "latency_us": lat,
            "policy_bytes": policy.nbytes,
            "build_s": build_s,
            "recall": recalls[backend],
        }
        rows.append(row)
        log(format_rows([row], header=False))

    log(format_rows([], header=True))
    human = load_pusht_lowdim()
    demo_sets = [("pusht", *human, 0)]
    if extra_demos:
        extra_s, extra_t = load_extra_pusht_demos(extra_demos, extra_episodes)
        demo_sets.append(("pusht+generated", human[0] + extra_s, human[1] + extra_t, len(extra_s)))
    sizes = ([250_000, 1_000_000] if synthetic else []) + ([10_000_000] if large else [])
    for n in sizes:
        demo_sets.append((f"synthetic-{n}", *_synthetic(n), 0))
    for name, states, targets, n_extra in demo_sets:
        obs = _queries(states, calls)
        feats = ad.features(obs)
        n_states = int(sum(len(s) for s in states))
        recalls = {}
        reference = None
        for backend in backends:
            # compile the generated kernels first (numba, once per metric): build_s
            # is the index alone
            small = cfg.replace(backend=backend)
            build_pusht_policy(small, states[:4], targets[:4]).query(feats[:2])
            t0 = time.perf_counter()
            n_fit = len(states) - n_extra  # the generated ones are added, not refitted
            policy = build_pusht_policy(
                cfg.replace(backend=backend), states[:n_fit], targets[:n_fit]
            )
            if n_extra:
                add_pusht_demos(policy, cfg, states[n_fit:], targets[n_fit:])
            build_s = time.perf_counter() - t0
            if reference is None:
                reference = policy  # numpy, the first backend
            recalls[backend] = recall(policy, reference, feats[:20])
            if n_states > 2_000_000 and backend not in ("ann", "blocks"):
                continue  # at 10M: the approximate index and blocks (numpy: recall only)
            few = calls if n_states <= 300_000 or backend != "numpy" else max(10, calls // 20)
            if name.startswith("pusht"):
                ctl = PushTController(policy, cfg)
                ctl.reset(seed=0)
                add(
                    backend,
                    n_states,
                    1,
                    "step",
                    _timeit(ctl.act, [(o,) for o in obs[:few]]),
                    policy,
                    build_s,
                )
            add(
                backend,
                n_states,
                1,
                "act",
                _timeit(policy.act, [(f,) for f in feats[:few]]),
                policy,
                build_s,
            )
            add(
                backend,
                n_states,
                1,
                "search",
                _timeit(policy.search, [(f[None],) for f in feats[:few]]),
                policy,
                build_s,
            )
            if name.startswith("pusht"):
                for batch in (64, 1024):
                    X = ad.features(_queries(states, batch, seed=batch))
                    reps = max(3, 2048 // batch)
                    lat = _timeit(policy.act_batch, [(X,)] * reps, warmup=1)
                    per_query = {k: v / batch for k, v in lat.items()}
                    add(backend, n_states, batch, "act", per_query, policy, build_s)
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    return {"rows": rows, "machine": machine}


LATENCY_COLUMNS = [
    ("backend", 8, "s", lambda r: r["backend"]),
    ("states", 10, "d", lambda r: r["n_states"]),
    ("batch", 6, "d", lambda r: r["batch"]),
    ("what", 7, "s", lambda r: r["what"]),
    ("p50 µs", 10, ".1f", lambda r: r["latency_us"]["p50"]),
    ("p99 µs", 10, ".1f", lambda r: r["latency_us"]["p99"]),
    ("bytes", 12, ",", lambda r: r["policy_bytes"]),
    ("build s", 8, ".2f", lambda r: r["build_s"]),
    ("recall", 6, ".3f", lambda r: r["recall"]),
]


def format_rows(rows: list[dict], header: bool = True) -> str:
    return format_table(rows, LATENCY_COLUMNS, header)
