"""The search engine: one interface, per-row K, an exact curve projection, cached kernels.

The reference here shares no code with the solvers: distances are written out
below from their definitions, each segment is sampled densely, and the
nearest demo is found by brute force over those samples.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from gpi import Angle, Euclidean, GPIPolicy, Quaternion, StateMetric, Term
from gpi.bench.engine import _adapter_pass, _naive_pass
from gpi.eval.report import engine_section
from gpi.search import numba_available
from gpi.search import warmup as kernel_warmup
from gpi.warmup import compile_kernels

EXACT = ["numpy", "tree"] + (["brute", "blocks"] if numba_available() else [])
try:
    import hnswlib  # noqa: F401

    ALL = EXACT + ["ann"]
except ImportError:
    ALL = EXACT


# -- an independent reference ----------------------------------------------------------
def _wrap(d):
    return (d + np.pi) % (2 * np.pi) - np.pi


def reference_distance(spec, x, P):
    """d(x, P[i]) for points P (M, n), from the definitions: spec is a list of
    (kind, coordinates, weight)."""
    total = np.zeros(len(P))
    for kind, idx, w in spec:
        idx = list(idx)
        if kind == "euclidean":
            total += w * np.sqrt(((P[:, idx] - x[idx]) ** 2).sum(axis=1))
        elif kind == "angle":
            total += w * np.sqrt((_wrap(P[:, idx] - x[idx]) ** 2).sum(axis=1))
        elif kind == "quaternion":
            total += w * 2 * np.arccos(np.minimum(np.abs(P[:, idx] @ x[idx]), 1.0))
    return total


def reference_points(spec, a, b, s):
    """Points at fractions s along the segment a → b, each term along its geodesic."""
    out = a + s[:, None] * (b - a)
    for kind, idx, _ in spec:
        idx = list(idx)
        if kind == "angle":
            out[:, idx] = a[idx] - s[:, None] * _wrap(a[idx] - b[idx])
        elif kind == "quaternion":
            qa, qb = a[idx], b[idx]
            if qa @ qb < 0:
                qb = -qb
            th = np.arccos(min(qa @ qb, 1.0))
            if np.sin(th) < 1e-9:
                out[:, idx] = qa + s[:, None] * (qb - qa)
            else:
                out[:, idx] = (
                    np.sin((1 - s) * th)[:, None] * qa + np.sin(s * th)[:, None] * qb
                ) / np.sin(th)
    return out


def reference_nearest(spec, x, demos, samples=20001):
    """Per demo, the smallest distance to its curve by dense sampling."""
    s = np.linspace(0.0, 1.0, samples)
    best = []
    for d in demos:
        dmin = reference_distance(spec, x, d).min()
        for j in range(len(d) - 1):
            dmin = min(
                dmin, reference_distance(spec, x, reference_points(spec, d[j], d[j + 1], s)).min()
            )
        best.append(dmin)
    return np.array(best)


def metric_of(spec, n):
    kinds = {"euclidean": Euclidean, "angle": Angle, "quaternion": Quaternion}
    terms = [
        Term(f"t{i}", tuple(idx), kinds[k](), w, "robot" if i == 0 else "env")
        for i, (k, idx, w) in enumerate(spec)
    ]
    return StateMetric(terms, n)


# -- 1. the solver is exact ------------------------------------------------------------
# Found by random search: golden-section search alone (no cut at the angle's
# antipode, which lies inside the segment) stops 0.087 above the true minimum.
BIMODAL = dict(
    spec=[("euclidean", (0, 1), 1.0), ("euclidean", (2,), 2.09281318), ("angle", (3,), 1.42575917)],
    x=np.array([1.70586125, 1.20934288, -1.12972424, 0.79627158]),
    a=np.array([1.47497495, 0.67749449, -0.62550446, -1.69621142]),
    b=np.array([2.01400278, 1.50636926, -1.22729822, -2.58213758]),
)


@pytest.mark.parametrize("backend", EXACT)
def test_curve_projection_is_exact_where_the_distance_has_two_minima_on_a_segment(backend):
    spec, x = BIMODAL["spec"], BIMODAL["x"]
    demo = np.stack([BIMODAL["a"], BIMODAL["b"]])
    far = demo + 50.0  # a second demo, far away
    want = reference_nearest(spec, x, [demo])[0]
    policy = GPIPolicy(
        k=1, metric=metric_of(spec, 4), actuated=[0, 1], backend=backend, precision="float64"
    ).fit([demo, far])
    got = policy.explain(x)["distance"][0]
    # dense sampling overestimates by at most the slope (< 5) times the step (5e-5)
    assert want - 2.5e-4 <= got <= want + 1e-9


SPECS = {
    "wide-euclidean+angle": [("euclidean", (0, 1, 2, 3), 1.0), ("angle", (4,), 0.7)],
    "two-angles": [("euclidean", (0, 1), 1.0), ("angle", (2, 3), 1.3)],
    "quaternion": [("euclidean", (0, 1, 2), 1.0), ("quaternion", (3, 4, 5, 6), 0.8)],
}


def curve_demos(rng, spec, n, E=4, T=6):
    demos = []
    for _ in range(E):
        d = np.cumsum(rng.normal(0, 0.6, (T, n)), axis=0) + rng.normal(0, 1, n)
        for kind, idx, _ in spec:
            idx = list(idx)
            if kind == "angle":  # large steps around ±π: antipodes inside segments
                d[:, idx] = _wrap(np.pi + np.cumsum(rng.normal(0, 0.9, (T, len(idx))), axis=0))
            if kind == "quaternion":
                q = rng.normal(0, 1, 4) + np.cumsum(rng.normal(0, 0.5, (T, 4)), axis=0)
                d[:, idx] = q / np.linalg.norm(q, axis=1, keepdims=True)
        demos.append(d)
    return demos


@pytest.mark.parametrize("name", list(SPECS))
@pytest.mark.parametrize("backend", EXACT)
def test_every_exact_backend_matches_dense_sampling(rng, name, backend):
    spec = SPECS[name]
    n = 1 + max(i for _, idx, _ in spec for i in idx)
    if backend in ("tree", "blocks") and any(k == "quaternion" for k, _, _ in spec):
        pytest.skip("no box bounds for quaternion terms")
    demos = curve_demos(rng, spec, n)
    policy = GPIPolicy(
        k=len(demos), metric=metric_of(spec, n), actuated=[0, 1], backend=backend,
        precision="float64",
    ).fit(demos)  # fmt: skip
    for _ in range(6):
        x = demos[rng.integers(len(demos))][rng.integers(6)] + rng.normal(0, 0.8, n)
        for kind, idx, _ in spec:
            if kind == "angle":
                x[list(idx)] = _wrap(x[list(idx)])
            if kind == "quaternion":
                x[list(idx)] /= np.linalg.norm(x[list(idx)])
        want = reference_nearest(spec, x, demos, samples=4001)
        e = policy.explain(x)
        got = np.full(len(demos), np.nan)
        got[e["demo"]] = e["distance"]
        # dense sampling overestimates by at most the sampling step times the slope
        assert np.all(got <= want + 1e-9)
        assert np.allclose(got, want, atol=2e-3)


# -- 2. K is per row -------------------------------------------------------------------
def ragged_setup(rng):
    spec = [("euclidean", (0, 1, 2, 3), 1.0), ("angle", (4,), 0.5)]
    n = 5
    demos = []
    for _ in range(6):
        d = np.cumsum(rng.normal(0, 0.3, (15, n)), axis=0) + rng.normal(0, 1.5, n)
        d[:, 4] = _wrap(np.pi + np.cumsum(rng.normal(0, 0.2, 15)))  # around ±π
        demos.append(d)
    X = np.concatenate(demos)[::9] + rng.normal(0, 0.3, (10, n))
    X[:, 4] = _wrap(X[:, 4])
    return metric_of(spec, n), demos, X


@pytest.mark.parametrize("backend", ALL)
def test_batched_equals_row_by_row_with_rows_that_allow_fewer_than_k_demos(rng, backend):
    metric, demos, X = ragged_setup(rng)
    policy = GPIPolicy(k=3, metric=metric, actuated=[0, 1], backend=backend).fit(demos)
    B, E, N = len(X), len(demos), policy.demos_.n_states
    demo_mask = np.ones((B, E), bool)
    demo_mask[0, 1:] = False  # row 0: one demo
    demo_mask[1, 2:] = False  # row 1: two demos
    state_mask = np.ones((B, N), bool)
    state_mask[2, policy.demos_.starts[3] :] = False  # row 2: demos 0-2 only
    exclude = np.full((B, 2), -1, np.int64)
    exclude[3] = [0, 1]
    full = policy.query(X, state_mask, demo_mask=demo_mask, exclude=exclude)
    counts = (full.demo >= 0).sum(axis=1)
    assert counts[0] == 1 and counts[1] == 2
    assert np.all(counts[2:] == 3)  # other rows keep K = 3
    for b in range(B):
        one = policy.query(
            X[b : b + 1], state_mask[b : b + 1], demo_mask=demo_mask[b : b + 1],
            exclude=exclude[b : b + 1],
        )  # fmt: skip
        k = counts[b]
        assert one.demo.shape == (1, k)
        assert np.array_equal(one.demo[0], full.demo[b, :k])
        assert np.allclose(one.distance[0], full.distance[b, :k], rtol=0, atol=0)
        assert np.allclose(one.action[0], full.action[b], rtol=0, atol=1e-15)
        assert np.all(full.weight[b, k:] == 0)


@pytest.mark.parametrize("backend", EXACT)
def test_exact_backends_agree_on_ragged_rows(rng, backend):
    metric, demos, X = ragged_setup(rng)
    kw = dict(k=3, metric=metric, actuated=[0, 1])
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    got = GPIPolicy(backend=backend, **kw).fit(demos)
    demo_mask = np.ones((len(X), len(demos)), bool)
    demo_mask[::2, 2:] = False
    a, b = ref.query(X, demo_mask=demo_mask), got.query(X, demo_mask=demo_mask)
    assert np.array_equal(a.demo, b.demo)
    assert np.allclose(a.action, b.action, atol=1e-9)


def test_a_row_with_no_demo_left_is_an_error_naming_the_row(rng):
    metric, demos, X = ragged_setup(rng)
    policy = GPIPolicy(k=3, metric=metric, actuated=[0, 1], backend="numpy").fit(demos)
    mask = np.ones((len(X), len(demos)), bool)
    mask[4] = False
    with pytest.raises(ValueError, match="query row 4"):
        policy.query(X, demo_mask=mask)


# -- 3. kernels are ordinary code, compiled once for every metric -----------------------
_PROBE = """
import json, sys, time
import numpy as np
from gpi import Angle, Euclidean, GPIPolicy, Quaternion, StateMetric, Term
w = float(sys.argv[1])
terms = [Term("a", (0, 1), Euclidean(), 1.0, "robot"), Term("t", (2,), Angle(), w, "env")]
if len(sys.argv) > 2:  # another shape of metric: one more term, of another kind
    terms.append(Term("u", (3,), Euclidean(), 2.0 * w, "env"))
n = 3 + (len(sys.argv) > 2)
rng = np.random.default_rng(0)
demos = [np.cumsum(rng.normal(0, 0.1, (20, n)), 0) for _ in range(3)]
t0 = time.perf_counter()
p = GPIPolicy(k=2, metric=StateMetric(terms, n), actuated=[0, 1], backend="blocks").fit(demos)
p.act(np.zeros(n))
dt = time.perf_counter() - t0
from gpi.search import kernels as k
print(json.dumps({"seconds": dt, "hits": sum(k.act.stats.cache_hits.values()),
                  "misses": sum(k.act.stats.cache_misses.values())}))
"""


def _probe(env, *args):
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, *args], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_a_new_metric_compiles_nothing_once_the_kernels_are_cached():
    env = dict(os.environ)  # the run's numba cache (conftest): warm after the first call
    env.pop("GPI_QUIET", None)
    _probe(env, "0.37")
    for args in (("0.91",), ("0.5", "wider")):  # other weights; another term and kind
        seen, err = _probe(env, *args)
        assert seen["hits"] >= 1 and seen["misses"] == 0, args
        assert "compiling" not in err  # said only when it happens


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_compilation_is_announced_when_the_cache_is_empty(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    env.pop("GPI_QUIET", None)
    code = "from gpi.search import kernels; kernels.announce_compilation()"
    err = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stderr  # fmt: skip
    assert "compiling the search kernels" in err


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_changing_weights_gains_or_lambdas_compiles_nothing(rng):
    from gpi.search import kernels

    demos = [np.cumsum(rng.normal(0, 0.1, (30, 3)), 0) for _ in range(4)]
    metric = lambda w: StateMetric([Term("a", (0, 1), Euclidean(), 1.0, "robot"),
                                    Term("t", (2,), Angle(), w, "env")], 3)  # fmt: skip
    p = GPIPolicy(k=2, metric=metric(0.3), actuated=[0, 1], backend="blocks").fit(demos)
    X = rng.normal(0, 0.3, (8, 3))
    p.act_batch(X)
    before = {f: len(getattr(kernels, f).overloads) for f in ("act", "search", "compose")}
    for change in ({"metric": metric(1.7)}, {"attraction_gain": [0.5, 2.0]},
                   {"lambda1": 0.7, "lambda2": 0.2, "beta": 3.0}):  # fmt: skip
        p.set_params(**change)
        fresh = GPIPolicy(**p.get_params()).fit(demos)
        np.testing.assert_array_equal(p.act_batch(X), fresh.act_batch(X))
    after = {f: len(getattr(kernels, f).overloads) for f in ("act", "search", "compose")}
    assert after == before


@pytest.mark.skipif(not numba_available(), reason="numba")
@pytest.mark.parametrize("projection", ["curve", "sample"])
def test_a_batchs_bound_from_its_neighbour_changes_no_answer(rng, projection):
    """The branch and bound starts each query of a batch from the bound its
    predecessor's answer gives (in a Z-order of the batch): the answers are those of
    the search with no starting bound, row by row and bit for bit, and so with the
    exact final bound given from the start."""
    from gpi.search.blocks import _NO_EXCLUDE, _NO_MASK, _NO_ORDER, batch_order

    spec = [("euclidean", (0, 1), 1.0), ("euclidean", (2, 3), 0.5), ("angle", (4,), 0.3)]
    demos = []
    for _ in range(12):
        t = np.linspace(0, 1, 60)[:, None]
        start, end = rng.uniform(-1, 1, 5), rng.uniform(-1, 1, 5)
        demos.append(start + t * (end - start) + rng.normal(0, 0.02, (60, 5)))
    policy = GPIPolicy(k=3, metric=metric_of(spec, 5), actuated=[0, 1],
                       projection=projection, backend="blocks").fit(demos)  # fmt: skip
    # near queries (a walk), far ones, and a repeated one
    X = np.concatenate([np.cumsum(rng.normal(0, 0.02, (40, 5)), 0), rng.uniform(-1, 1, (40, 5))])
    X = np.concatenate([X, X[:3]])
    ix = policy.index_
    curve = projection == "curve"

    def run(order, tau0):
        return ix.kernels.block_rows(X, *ix._args, _NO_MASK, _NO_MASK, _NO_EXCLUDE, 3, curve,
                                     *ix.program, ix.n_cuts, order, tau0)[:3]  # fmt: skip

    plain = run(_NO_ORDER, np.full(len(X), np.inf))
    vertex = ix.kernels.block_rows(X, *ix._args, _NO_MASK, _NO_MASK, _NO_EXCLUDE, 3, False,
                                   *ix.program, ix.n_cuts, _NO_ORDER,
                                   np.full(len(X), np.inf))[2][:, 2]  # fmt: skip
    order = batch_order(X)
    assert sorted(order.tolist()) == list(range(len(X)))
    for got in (run(order, np.zeros(0)), run(_NO_ORDER, np.zeros(0)), run(_NO_ORDER, vertex)):
        for a, b in zip(got, plain):
            np.testing.assert_array_equal(a, b)
    rows = np.stack([policy.act(x) for x in X])
    np.testing.assert_array_equal(policy.act_batch(X), rows)


@pytest.mark.skipif(not numba_available(), reason="numba")
@pytest.mark.parametrize("name", ["wide-euclidean+angle", "two-angles", "quaternion"])
def test_a_solve_stopped_at_a_limit_changes_no_answer_at_or_below_it(rng, name):
    """The curve phase solves a segment with a limit (its demo's best and the K-th
    best so far): the solve may stop once convexity proves its answer exceeds the
    limit. Every answer at or below the limit is the full solve's, bit for bit; every
    other is above the limit; and on segments whose answer is well above it the
    solve does stop."""
    from gpi.search import kernels
    from gpi.search.program import HEAD

    spec = SPECS[name]
    n = 1 + max(i for _, idx, _ in spec for i in idx)
    demos = curve_demos(rng, spec, n, E=3, T=12)
    policy = GPIPolicy(k=1, metric=metric_of(spec, n), actuated=[0, 1], backend="brute",
                       precision="float64").fit(demos)  # fmt: skip
    ix = policy.index_
    PI, PF = ix.program
    cuts, prep = np.empty(max(ix.n_cuts, 1)), np.empty(kernels._PREP * PI[HEAD, 0])
    X = np.stack([demos[rng.integers(3)][rng.integers(12)] + rng.normal(0, 0.8, n)
                  for _ in range(20)])  # fmt: skip
    for kind, idx, _ in spec:
        if kind == "quaternion":
            X[:, list(idx)] /= np.linalg.norm(X[:, list(idx)], axis=1, keepdims=True)
    XT = np.ascontiguousarray(X.T)
    valid = np.flatnonzero(ix.segments.valid)
    stopped = 0
    for b in range(len(X)):
        for j in valid:
            full = kernels.solve(XT, b, ix.F, j, PI, PF, cuts, prep, np.inf)
            for limit in full[0] * np.array([0.0, 0.5, 0.9, 0.999, 1.0, 1.001, 2.0]):
                got = kernels.solve(XT, b, ix.F, j, PI, PF, cuts, prep, limit)
                if full[0] <= limit:
                    assert got == full
                else:
                    assert got[0] > limit
                    stopped += got[0] == np.inf
    assert stopped >= 1.5 * len(X) * len(valid)  # most of the limits at or below half


def test_auto_never_waits_for_a_compile(monkeypatch):
    """Issue 42: on a machine whose numba cache lacks the kernels, "auto" fits on the
    numpy path at once (the same answers) and starts the compile in the background;
    with the kernels cached it takes them."""
    import numpy as np

    import gpi.search.program as program
    from gpi import GPIPolicy

    started = []
    monkeypatch.setattr(program, "kernels_cached", lambda kernel_set: False)
    monkeypatch.setattr(program, "compile_in_background",
                        lambda kernel_set: started.append(kernel_set) or True)  # fmt: skip
    monkeypatch.setenv("GPI_QUIET", "1")
    rng = np.random.default_rng(0)
    D = [np.cumsum(rng.normal(0, 0.1, (30, 2)), 0) for _ in range(4)]
    cold = GPIPolicy(backend="auto").fit(D)
    # what the policy would use: blocks on its float32 states
    assert cold.backend_ == "numpy" and started == ["blocks/float32"]
    monkeypatch.setattr(program, "kernels_cached", lambda kernel_set: True)
    warm = GPIPolicy(backend="auto").fit(D)
    assert warm.backend_ == "blocks"
    X = rng.normal(0, 1, (20, 2))
    # the same answers to rounding (the fused compiled composition sums in its own order)
    np.testing.assert_allclose(cold.act_batch(X), warm.act_batch(X), rtol=1e-12, atol=1e-15)


def test_an_evaluation_waits_for_the_compiled_kernels(monkeypatch):
    """Issue 42: an evaluation's answers are the compiled kernels' on every machine.
    Under `evaluate` (GPI_AUTO_WAITS), "auto" waits for the kernels' one compile on a
    machine whose cache lacks them, where a plain fit answers on the numpy path at
    once; the numpy path is not bit for bit the compiled one, and on PushT's default
    policy one dp episode of 50 ended otherwise on it."""
    import numpy as np

    import gpi.search.program as program
    import gpi.search.warmup as kernel_warmup
    from gpi import GPIPolicy

    cached = {"blocks/float32": False}
    started = []

    def compile_now(kernel_set):  # the background compile, done at once here
        started.append(kernel_set)
        cached[kernel_set] = True
        return True

    monkeypatch.setattr(kernel_warmup, "kernels_cached", lambda s: cached.get(s, False))
    monkeypatch.setattr(kernel_warmup, "compile_in_background", compile_now)
    monkeypatch.setattr(kernel_warmup, "_running", lambda: False)
    monkeypatch.setattr(program, "kernels_cached", lambda s: cached.get(s, False))
    monkeypatch.setattr(program, "compile_in_background", lambda s: True)
    monkeypatch.setenv("GPI_QUIET", "1")
    rng = np.random.default_rng(0)
    D = [np.cumsum(rng.normal(0, 0.1, (30, 2)), 0) for _ in range(4)]
    assert GPIPolicy(backend="auto").fit(D).backend_ == "numpy"  # no wait outside
    monkeypatch.setenv(program.AUTO_WAITS_ENV, "1")
    assert GPIPolicy(backend="auto").fit(D).backend_ == "blocks"
    assert started == ["blocks/float32"]
    # a compile that ends without marking its kernels (a cache it cannot write): the
    # kernels compile in this process at their first call, still not on numpy
    cached["blocks/float32"] = False
    started.clear()
    monkeypatch.setattr(kernel_warmup, "compile_in_background",
                        lambda s: started.append(s) or True)  # fmt: skip
    assert GPIPolicy(backend="auto").fit(D).backend_ == "blocks"
    assert started == ["blocks/float32"]


def test_evaluate_sets_the_wait_for_its_fits_and_restores_it(monkeypatch, tmp_path):
    import os

    import gpi.search.program as program
    from gpi.eval import harness

    seen = []
    real = harness._runner_class

    def spy(task):
        seen.append(os.environ.get(program.AUTO_WAITS_ENV))
        return real(task)

    monkeypatch.delenv(program.AUTO_WAITS_ENV, raising=False)
    monkeypatch.setattr(harness, "_runner_class", spy)
    from gpi.tasks.pusht import PUSHT_PRESETS

    spec = {"config": PUSHT_PRESETS["tuned"].to_dict(), "demo_episodes": [0, 1, 2]}
    harness.evaluate("pusht", spec, (100000, 100001), workers=1, progress=False, max_steps=3)
    assert seen == ["1"] and program.AUTO_WAITS_ENV not in os.environ


def test_warmup_compiles_what_a_policy_uses_and_says_so(capsys):
    from gpi.cli import main
    from gpi.search.warmup import kernels_cached

    assert main(["warmup", "--quiet"]) == 0
    assert "search kernels ready" in capsys.readouterr().out
    assert kernels_cached()


@pytest.mark.skipif(not numba_available(), reason="numba")
def test_the_fused_query_gives_the_bits_of_search_then_compose(rng):
    """`kernels.query` searches and composes in one call (the runtime's step); the same
    bits as the search and the composition called one after the other, restricted rows
    that find fewer than K demos included."""
    metric, demos, X = ragged_setup(rng)
    policy = GPIPolicy(k=3, metric=metric, actuated=[0, 1], backend="blocks").fit(demos)
    B, E = len(X), len(demos)
    demo_mask = np.ones((B, E), bool)
    demo_mask[0, 1:] = False
    exclude = np.full((B, 3), -1, np.int64)
    exclude[3] = [0, 1, 2]
    fused = policy.query(X, demo_mask=demo_mask, exclude=exclude)
    demo, flat, dist = policy.search(X, demo_mask=demo_mask, exclude=exclude)
    parts = policy.index_.compose(X, demo, flat, dist, policy._flows)
    for got, want in zip((fused.demo, fused.distance, fused.weight, fused.point,
                          fused.progression, fused.attraction, fused.action),
                         (demo, dist, *parts)):  # fmt: skip
        np.testing.assert_array_equal(got, want)


def test_the_benchmarks_numpy_pass_finds_the_searchs_demos(rng):
    """The engine benchmark's reference (`act_over_naive`): one numpy pass over the
    states gives the k nearest demos the search gives (projection "sample")."""
    metric, demos, X = ragged_setup(rng)
    policy = GPIPolicy(k=3, metric=metric, actuated=[0, 1], projection="sample",
                       backend="numpy").fit(demos)  # fmt: skip
    run = _naive_pass(policy)
    for x in X:
        assert set(run(x).tolist()) == set(policy.search(x[None])[0][0].tolist())


def test_the_benchmarks_adapter_pass_is_the_controllers_work_around_the_runtime():
    """`adapter_us` (the step's least cost beside `act`) times what PushT's controller
    does around the runtime: from the runtime's velocity, the same env target."""
    from gpi.data.pusht import load_pusht_lowdim
    from gpi.tasks.pusht import PUSHT_PRESETS, PushTController, build_pusht_policy

    cfg = PUSHT_PRESETS["tuned"].replace(backend="numpy")
    states, targets = load_pusht_lowdim()
    ctl = PushTController(build_pusht_policy(cfg, states[:5], targets[:5]), cfg)
    ctl.reset(seed=0)
    run = _adapter_pass(cfg)
    for obs in states[7][::20]:
        target = ctl.act(obs)
        u = ctl.runtime.last_query.action  # the runtime's step (no smoothing here)
        assert np.array_equal(run(obs, u)[0], target)


def test_the_engine_table_shows_the_step_and_the_reference_ratios(tmp_path):
    row = {"code": "installed", "commit": "abc1234", "act_us": 30.0, "step_us": 45.0,
           "step_over_act": 1.5, "act_over_naive": 61.0, "kdtree_call_us": 20.0,
           "adapter_us": 12.0, "least_step_over_act": 1.4}  # fmt: skip
    path = tmp_path / "bench_engine.json"
    path.write_text(json.dumps({"rows": [row], "threads": 1, "cpu_count": 2}))
    table = engine_section(path)
    assert "| runtime step ÷ `act` | 1.50× |" in table
    assert "(the adapter and `act`, the runtime free) | 1.40× |" in table
    assert "(observation, block frame and back) | 12.0 µs |" in table
    assert "61×" in table and "20.0 µs" in table
    assert "| search p50 | – |" in table  # a figure an older tree did not measure
    # before: the generated set's size was written into the label (133,116 after it shrank)
    assert "runtime step ÷ `act`, the states (human + generated)" in table
    row["n_states_generated"] = 90836.0
    path.write_text(json.dumps({"rows": [row], "threads": 1, "cpu_count": 2}))
    assert "runtime step ÷ `act`, 90,836 states (human + generated)" in engine_section(path)


@pytest.mark.skipif(not numba_available(), reason="numba")
def test_a_kernel_set_counts_as_compiled_only_when_marked_from_the_present_source(
    tmp_path, monkeypatch
):
    """Issue 42: "auto" waits for the set a policy uses, not for every set; a set counts
    as compiled once `gpi warmup` marked it, from the source numba compiled (a change
    to any kernel source drops the marks with the cache, at the package's import)."""
    from gpi.search import kernels

    compile_kernels(progress=False)  # the default set (from the cache: seconds)
    assert kernel_warmup.kernels_cached("blocks/float32")
    monkeypatch.setattr(kernels, "cache_folder", lambda: str(tmp_path))
    monkeypatch.setattr(kernels, "_sources_stamp", lambda: "10 20")
    kernels._drop_stale_cache()
    assert not kernel_warmup.kernels_cached("blocks/float32")  # never marked there
    kernel_warmup.mark_compiled("blocks/float32")
    assert kernel_warmup.kernels_cached("blocks/float32")
    assert not kernel_warmup.kernels_cached("blocks/float64")  # another set
    kernels._drop_stale_cache()  # the same sources: the mark stays
    assert kernel_warmup.kernels_cached("blocks/float32")
    monkeypatch.setattr(kernels, "_sources_stamp", lambda: "11 20")
    kernels._drop_stale_cache()  # the next import, after a source changed
    assert not kernel_warmup.kernels_cached("blocks/float32")  # the source changed since
    assert kernel_warmup.kernel_set_of("brute", np.dtype("float64")) == "brute/float64"


@pytest.mark.skipif(not numba_available(), reason="numba")
def test_a_change_to_any_kernel_source_drops_the_cached_kernels(tmp_path, monkeypatch):
    """numba checks a cached kernel against its own file only, while the kernels inline
    functions of their sibling modules: an edit to distance.py left blocks.search's stale
    machine code in use. The package's stamp of every source drops the cache entries."""
    from gpi.search import kernels

    monkeypatch.setattr(kernels, "cache_folder", lambda: str(tmp_path))
    stale = [tmp_path / "blocks.search-110.py311.nbi", tmp_path / "distance.x-1.py311.1.nbc"]
    other = tmp_path / "somebody_else.f-3.py311.nbi"
    for f in (*stale, other):
        f.write_text("x")
    (tmp_path / "gpi-kernel-sources.stamp").write_text("an older source")
    kernels._drop_stale_cache()
    assert not any(f.exists() for f in stale) and other.exists()
    assert (tmp_path / "gpi-kernel-sources.stamp").read_text() == kernels._sources_stamp()
    fresh = tmp_path / "blocks.search-110.py311.nbi"
    fresh.write_text("x")  # written by numba from the present sources: kept
    kernels._drop_stale_cache()
    assert fresh.exists()


@pytest.mark.skipif(not numba_available(), reason="numba")
def test_a_batch_on_several_threads_gives_the_same_bits(rng):
    """Issue 42 item 3: n_jobs cuts a batch (in locality order) across threads; each
    row's answer is the same, restricted rows and rows that find fewer than K demos
    included."""
    metric, demos, X0 = ragged_setup(rng)
    X = np.concatenate([X0 + rng.normal(0, 0.05, X0.shape) for _ in range(30)])  # 300 rows
    one = GPIPolicy(k=3, metric=metric, actuated=[0, 1], backend="blocks").fit(demos)
    many = GPIPolicy(k=3, metric=metric, actuated=[0, 1], backend="blocks", n_jobs=3).fit(demos)
    np.testing.assert_array_equal(many.act_batch(X), one.act_batch(X))
    B, E = len(X), len(demos)
    demo_mask = np.ones((B, E), bool)
    demo_mask[::7, 1:] = False  # some rows: one demo
    exclude = np.full((B, 2), -1, np.int64)
    exclude[::5] = [0, 1]
    a = one.query(X, demo_mask=demo_mask, exclude=exclude)
    b = many.query(X, demo_mask=demo_mask, exclude=exclude)
    for f in ("demo", "index", "distance", "weight", "point", "progression", "attraction",
              "action"):  # fmt: skip
        np.testing.assert_array_equal(getattr(b, f), getattr(a, f))


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2"])
def test_n_jobs_must_be_a_count_of_threads(bad):
    with pytest.raises(ValueError, match="n_jobs"):
        GPIPolicy(n_jobs=bad).fit([np.zeros((3, 2)), np.ones((3, 2))])


def test_the_engine_bench_keeps_a_row_for_a_tree_without_a_figure():
    """Before: an older tree without n_jobs gave None for the batch on every core and
    the median over its rounds failed the whole benchmark."""
    from gpi.bench.engine import _median

    assert _median([None, None, None]) is None
    assert _median([3.0, None, 1.0]) == 2.0


def test_the_bench_names_the_commit_of_an_exported_tree(tmp_path):
    """Before: `make bench` exported the base tree into out/bench-base (inside the
    checkout) and the table named the checkout's HEAD as its commit."""
    from gpi.bench.engine import _commit

    def git(*args):
        return subprocess.run(["git", "-C", str(tmp_path), *args], capture_output=True,
                              text=True, check=True).stdout.strip()  # fmt: skip

    try:
        git("init", "-q")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("needs git")
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.py").write_text("x = 1\n")
    git("add", "src")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "tree")
    assert _commit(str(tmp_path / "src")) == git("rev-parse", "--short", "HEAD")
    export = tmp_path / "out" / "bench-base"
    (export / "src").mkdir(parents=True)
    (export / "src" / "a.py").write_text("x = 0\n")
    assert _commit(str(export / "src")) is None  # untracked: not at the checkout's HEAD
    (export / "COMMIT").write_text("abc1234\n")
    assert _commit(str(export / "src")) == "abc1234"
