"""The search engine's benchmark (issue 14): compilation on first use, steady state, batches.

Rows, on the PushT demos (25,650 states), the tuned preset's metric, K = 3, curve
projection, no restriction, one thread:

* `first_act_s`: wall time of the first `act` in a fresh Python process (the
  policy already fitted), after an earlier process has run once (so numba's
  on-disk cache, where the code can use it, is warm); and the first-ever
  time, with an empty cache folder; `first_fit_act_s`: the fit and the first
  `act` together (an index may load or compile its kernels at fit);
* `act_us` / `search_us`: p50 of single calls after warm-up;
* `batch1024_us_per_query`: `act_batch` on 1024 queries, per query;
* `later_metric_first_act_s`: the first `act` (after `fit` returned) in a fresh
  process with the warm cache, for metrics the cache has not seen (other weights),
  the largest of three;
* `first_act_after_new_weights_ms`: the first `act` after `set_params` gave the
  fitted policy new metric weights;
* `act_1m_us`: p50 of single calls on a million demo states (the PushT demos
  and 38 copies of them, each shifted by a few pixels: 1,000,350 states);
* `batch1024_cores_us_per_query`: the same batch with `n_jobs=-1` (threads over
  every core: 2 here);
* `kdtree_us_per_query`: scipy's cKDTree answering a plain 1024-point 3-NN batch
  on the same features (a scale, not a like-for-like search); `kdtree_call_us`: one
  point per call, from Python;
* `first_fit_act_ever_auto_s`: fit and first `act` on an empty cache with backend
  "auto" (the numpy path answers while the kernels compile in the background);
* `naive_us`, `naive_1m_us`: one numpy pass (the metric's distance to every demo
  state, each demo's nearest, the k best) at 25,650 and 1,000,350 states, and
  `act_over_naive*` the ratio to `act`;
* `step_us`: p50 of the runtime step a user's env loop calls (PushT's controller:
  adapter, the preset's runtime options, the policy), `step_over_act` its ratio to
  `act`; `*_generated`: the same with the shipped generated demos added (90,836
  states);
* `adapter_us`: p50 of what PushT's controller does around the runtime (the
  observation read, the block frame and back to an env target), and
  `least_step_over_act` = (`adapter_us` + `act_us`) / `act_us`: the ratio a step
  could reach with the runtime's own work free.

`gpi bench engine [--src DIR ...]` measures the installed code, or each source
tree given (e.g. a checkout of an older commit), in one run, side by side.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import gpi.data
from gpi.data.pusht import load_extra_pusht_demos
from gpi.search import warmup as kernel_warmup  # (runpy runs this file in older trees too)
from gpi.tasks.pusht import PushTAdapter, PushTController, add_pusht_demos, build_pusht_policy
from gpi.tasks.pusht.adapter import pusht_metric

__all__ = ["measure_here", "run_engine_bench", "format_engine_rows", "timeit_us"]

_SETUP = """
import os, time, numpy as np
from gpi.data.pusht import load_pusht_lowdim
from gpi.tasks.pusht import PUSHT_PRESETS, PushTAdapter, build_pusht_policy
cfg = PUSHT_PRESETS["tuned"].replace(backend=os.environ.get("GPI_BENCH_BACKEND", "blocks"))
if os.environ.get("GPI_BENCH_W_ANGLE"):  # another metric: the angle term's weight changed
    cfg = cfg.replace(w_angle=float(os.environ["GPI_BENCH_W_ANGLE"]))
states, targets = load_pusht_lowdim()
t_fit = time.perf_counter()
policy = build_pusht_policy(cfg, states, targets)
t_fit = time.perf_counter() - t_fit
feats, _ = PushTAdapter(cfg.frame).demos(states[:2], targets[:2])
x = feats[0][3] + 1.0
"""

_FIRST = (
    _SETUP
    + """
t0 = time.perf_counter()
policy.act(x)
print("FIRST", time.perf_counter() - t0, t_fit)
"""
)


def timeit_us(fn, calls: list, warmup: int = 5) -> dict:
    """p50 and p99 wall time in µs of fn(*args) over `calls`, after `warmup` calls."""
    for args in calls[:warmup]:
        fn(*args)
    times = np.empty(len(calls))
    for i, args in enumerate(calls):
        t0 = time.perf_counter()
        fn(*args)
        times[i] = time.perf_counter() - t0
    us = times * 1e6
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99))}


def _commit(path: str) -> str | None:
    """The git commit a source tree is at: the one a `COMMIT` file in it or beside it
    names (an export: `make bench` writes it beside its `git archive` of the base),
    else its checkout's HEAD where the checkout tracks the tree (an untracked copy
    inside a checkout, as `out/bench-base/src`, is not at that HEAD); None otherwise."""
    for named in (os.path.join(path, "COMMIT"), os.path.join(os.path.dirname(path), "COMMIT")):
        if os.path.isfile(named):
            with open(named) as f:
                return f.read().strip() or None
    try:
        tracked = subprocess.run(["git", "-C", path, "ls-files", "--", "."],
                                 capture_output=True, text=True).stdout.strip()  # fmt: skip
        if not tracked:
            return None
        out = subprocess.run(
            ["git", "-C", path, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        )
    except OSError:
        return None
    return out.stdout.strip() or None


def _first_act_seconds(
    src: str | None, cache_dir: str, w_angle: float | None = None, backend: str = "blocks"
) -> tuple[float, float]:
    env = dict(os.environ, GPI_BENCH_BACKEND=backend)
    if w_angle is not None:
        env["GPI_BENCH_W_ANGLE"] = repr(w_angle)
    env["NUMBA_CACHE_DIR"] = cache_dir
    env["GPI_KERNEL_DIR"] = os.path.join(cache_dir, "gpi-kernels")  # where older trees wrote
    env["NUMBA_NUM_THREADS"] = "1"
    if src is not None:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    try:
        out = subprocess.run(
            [sys.executable, "-c", _FIRST], env=env, capture_output=True, text=True, check=True
        ).stdout
    finally:
        if backend == "auto":  # what the first act started, stopped before the next row
            kernel_warmup.stop_background_compile()
    first = next(line.split() for line in out.splitlines() if line.startswith("FIRST"))
    return float(first[1]), float(first[2])  # (the first act, the fit before it)


def measure_here(calls: int = 2000) -> dict:
    """Steady-state figures of the code importable in this process."""
    from scipy.spatial import cKDTree

    scope: dict = {}
    exec(_SETUP, scope)  # the same set-up text the fresh processes run
    policy, cfg = scope["policy"], scope["cfg"]

    rng = np.random.default_rng(1)
    flat = np.concatenate(scope["states"])
    obs = flat[rng.integers(0, len(flat), calls)].copy()
    obs[:, :4] += rng.normal(0, 5, (calls, 4))
    feats = PushTAdapter(cfg.frame).features(obs)

    def p50(fn, args) -> float:
        return timeit_us(fn, args, warmup=20)["p50"]

    act = p50(policy.act, [(f,) for f in feats])
    # a new weight on the fitted policy: the first act after it (nothing to compile)

    policy.set_params(metric=pusht_metric(cfg.w_agent, cfg.w_block, 0.5 * cfg.w_angle))
    t0 = time.perf_counter()
    policy.act(feats[0])
    reweighted_ms = (time.perf_counter() - t0) * 1e3
    policy.set_params(metric=pusht_metric(cfg.w_agent, cfg.w_block, cfg.w_angle))
    search = p50(policy.search, [(f[None],) for f in feats])
    X = np.ascontiguousarray(feats[:1024])
    batch = p50(policy.act_batch, [(X,)] * 20) / len(X)
    try:  # the batch on every core (n_jobs; an older tree has no such parameter)
        policy.set_params(n_jobs=-1)
        batch_cores = p50(policy.act_batch, [(X,)] * 20) / len(X)
        policy.set_params(n_jobs=1)
    except ValueError:
        batch_cores = None
    tree = cKDTree(policy.demos_.states.astype(np.float64))
    kd = p50(lambda q: tree.query(q, 3, workers=1), [(X,)] * 20) / len(X)
    kd_call = p50(lambda q: tree.query(q, 3, workers=1), [(f,) for f in feats])
    naive = p50(_naive_pass(policy), [(f,) for f in feats[: calls // 4]])
    # the runtime step: the task's controller (adapter, runtime options, the policy)
    step = p50(_stepper(policy, cfg), [(o,) for o in obs])
    # what the controller does around the runtime (the observation read, the block
    # frame and back): with `act` it bounds the step from below, the runtime free
    adapter = p50(_adapter_pass(cfg), [(o, f[None, 0:2]) for o, f in zip(obs, feats)])
    more = _with_generated(scope)
    more_feats = feats[: calls // 2]
    step_133k = p50(_stepper(more, cfg), [(o,) for o in obs[: calls // 2]])
    act_133k = p50(more.act, [(f,) for f in more_feats])
    big = _million_state_policy(scope, rng)
    act_1m = p50(big.act, [(f,) for f in feats[: calls // 4]])
    naive_1m = p50(_naive_pass(big), [(f,) for f in feats[:20]])
    return {
        "act_us": act,
        "search_us": search,
        "batch1024_us_per_query": batch,
        "batch1024_cores_us_per_query": batch_cores,
        "kdtree_us_per_query": kd,
        "kdtree_call_us": kd_call,
        "naive_us": naive,
        "act_over_naive": naive / act,
        "step_us": step,
        "step_over_act": step / act,
        "adapter_us": adapter,
        "least_step_over_act": (adapter + act) / act,
        "n_states_generated": int(more.demos_.n_states),
        "act_generated_us": act_133k,
        "step_generated_us": step_133k,
        "step_over_act_generated": step_133k / act_133k,
        "act_1m_us": act_1m,
        "naive_1m_us": naive_1m,
        "act_over_naive_1m": naive_1m / act_1m,
        "first_act_after_new_weights_ms": reweighted_ms,
    }


def _naive_pass(policy):
    """One numpy pass: the metric's distance from the query to every demo state, then
    each demo's nearest and the k best (what a first implementation would write)."""
    S = np.asarray(policy.demos_.states, np.float64)
    episode = np.repeat(np.arange(policy.demos_.n_episodes), policy.demos_.lengths)
    metric, k = policy.metric_, policy.k_

    def run(x):
        d = metric.distance(x[None, :], S)
        per_demo = np.full(policy.demos_.n_episodes, np.inf)
        np.minimum.at(per_demo, episode, d)
        return np.argpartition(per_demo, k - 1)[:k]

    return run


def _adapter_pass(cfg):
    """PushT's adapter around one step, the runtime left out: the observation read,
    its features (the block frame) and a displacement back to an env target."""
    adapter = PushTAdapter(cfg.frame)

    def run(obs, u):
        batch, _ = adapter.observe(obs)
        adapter.features(batch)
        return adapter.env_action(batch, u)

    return run


def _stepper(policy, cfg):
    """PushT's controller on `policy` (the runtime step a user's env loop calls)."""
    ctl = PushTController(policy, cfg)
    ctl.reset(seed=0)
    return ctl.act


def _with_generated(scope: dict):
    """The preset's policy on the human demos and the shipped generated ones (90,836
    states), added as `--extra-demos` does."""
    shipped = os.path.join(os.path.dirname(gpi.data.__file__), "pusht_generated.npz")
    policy = build_pusht_policy(scope["cfg"], scope["states"], scope["targets"])
    extra_s, extra_t = load_extra_pusht_demos([shipped])
    add_pusht_demos(policy, scope["cfg"], extra_s, extra_t)
    return policy


def _million_state_policy(scope: dict, rng):
    """The preset's policy on the PushT demos and 38 shifted copies (1,000,350 states)."""

    states, targets = scope["states"], scope["targets"]
    big_s, big_t = list(states), list(targets)
    for _ in range(38):
        shift = np.zeros(5)
        shift[:4] = rng.normal(0, 3.0, 4)  # agent and block, in pixels
        big_s += [s + shift for s in states]
        big_t += [t + shift[:2] for t in targets]
    return build_pusht_policy(scope["cfg"], big_s, big_t)


def _steady(src: str | None) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    if src is not None:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    # this file's copy of the measurement (an older tree may not have it)
    code = (
        f"import json, runpy; m = runpy.run_path({__file__!r}); "
        "print('ROW', json.dumps(m['measure_here']()))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout
    return json.loads(next(x[4:] for x in out.splitlines() if x.startswith("ROW ")))


def _median(values) -> float | None:
    """The median of the figures a tree measured (None where it measures none: a
    figure an older tree cannot take)."""
    got = [float(v) for v in values if v is not None]
    return float(np.median(got)) if got else None


def run_engine_bench(sources: list[str | None], rounds: int = 3, log=print) -> dict:
    """One row per source tree (None: the installed code): first act, steady state.

    The steady-state figures are medians over `rounds` processes per tree, the trees
    taking turns, so that a slow spell of a shared machine falls on all of them."""
    firsts = {}
    for src in sources:
        with tempfile.TemporaryDirectory() as cache:  # "auto": numpy until compiled
            try:
                auto_act, auto_fit = _first_act_seconds(src, cache, backend="auto")
                auto = auto_act + auto_fit
            except subprocess.CalledProcessError:  # a tree without "auto"
                auto = None
        with tempfile.TemporaryDirectory() as cache:
            first_ever, fit_ever = _first_act_seconds(src, cache)
            warm = [_first_act_seconds(src, cache) for _ in range(3)]
            # later metrics (other weights) in fresh processes on the same warm cache
            later = [_first_act_seconds(src, cache, w) for w in (0.3, 0.7, 1.9)]
        firsts[src] = (first_ever, fit_ever, warm, later, auto)
    runs = {src: [] for src in sources}
    for _ in range(rounds):
        for src in sources:
            runs[src].append(_steady(src))
    rows = []
    for src in sources:
        first_ever, fit_ever, warm, later, auto = firsts[src]
        keys = runs[src][0].keys()
        row = {
            "code": src or "installed",
            "commit": _commit(src or os.path.dirname(__file__)),
            "first_act_ever_s": first_ever,
            "first_act_s": float(np.median([a for a, _ in warm])),
            # fit + first act: where compiling moved into fit (an index's own kernels)
            "first_fit_act_ever_s": first_ever + fit_ever,
            # the same with backend "auto": the numpy path while the kernels compile
            "first_fit_act_ever_auto_s": auto,
            "first_fit_act_s": float(np.median([a + f for a, f in warm])),
            # fit returning to the first act returning, a metric the cache has not seen
            "later_metric_first_act_s": float(np.max([a for a, _ in later])),
            **{k: _median(r[k] for r in runs[src]) for k in keys},
            "rounds": rounds,
        }
        rows.append(row)
        log(format_engine_rows([row], header=not rows[:-1]))
    return {"rows": rows, "threads": 1, "cpu_count": os.cpu_count()}


def format_table(rows: list[dict], columns: list[tuple], header: bool = True) -> str:
    """Fixed-width rows: columns are (title, width, format spec, value of a row); text
    ("s") left-aligned, numbers right-aligned."""

    def align(spec: str) -> str:
        return "<" if spec == "s" else ">"

    lines = []
    if header:
        lines.append(" ".join(f"{t:{align(k)}{w}}" for t, w, k, _ in columns))
    for r in rows:
        lines.append(" ".join(f"{format(get(r), k):{align(k)}{w}}" for _, w, k, get in columns))
    return "\n".join(lines)


ENGINE_COLUMNS = [
    ("code", 28, "s", lambda r: f"{r['code'][-18:]} {r.get('commit') or ''}"),
    ("first ever s", 12, ".2f", lambda r: r["first_act_ever_s"]),
    ("first s", 8, ".2f", lambda r: r["first_act_s"]),
    ("fit+first ever s", 16, ".2f", lambda r: r.get("first_fit_act_ever_s", float("nan"))),
    ("fit+first s", 11, ".2f", lambda r: r.get("first_fit_act_s", float("nan"))),
    ("act µs", 8, ".1f", lambda r: r["act_us"]),
    ("search µs", 10, ".1f", lambda r: r["search_us"]),
    ("1024 µs/q", 10, ".2f", lambda r: r["batch1024_us_per_query"]),
    ("kd-tree µs/q", 12, ".2f", lambda r: r["kdtree_us_per_query"]),
    ("1M act µs", 10, ".1f", lambda r: r.get("act_1m_us", float("nan"))),
    ("new metric s", 12, ".2f", lambda r: r.get("later_metric_first_act_s", float("nan"))),
    ("reweight ms", 11, ".1f", lambda r: r.get("first_act_after_new_weights_ms", float("nan"))),
]


def format_engine_rows(rows: list[dict], header: bool = True) -> str:
    return format_table(rows, ENGINE_COLUMNS, header)
