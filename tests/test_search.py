"""Backends agree with the numpy reference: actions and explain() output."""

import numpy as np
import pytest

from gpi import Angle, AxialAngle, Cosine, Euclidean, GPIPolicy, Quaternion, StateMetric, Term
from gpi.search import numba_available, resolve_backend

needs_numba = pytest.mark.skipif(not numba_available(), reason="numba not installed")


def metrics():
    yield "euclidean", Euclidean(), 3
    yield (
        "pusht-like",
        StateMetric(
            [
                Term("a", (0, 1), Euclidean(), 2.0, "robot"),
                Term("b", (2, 3), Euclidean(), 0.5, "env"),
                Term("t", (4,), Angle(), 0.3, "env"),
            ],
            5,
        ),
        5,
    )
    yield (
        "axial+cosine",
        StateMetric(
            [
                Term("a", (0, 1), Euclidean(), 1.0, "robot"),
                Term("ax", (2,), AxialAngle(), 0.7, "env"),
                Term("z", (3, 4, 5), Cosine(), 0.4, "env"),
            ],
            6,
        ),
        6,
    )
    yield (
        "quaternion",
        StateMetric(
            [
                Term("p", (0, 1, 2), Euclidean(), 1.0, "robot"),
                Term("q", (3, 4, 5, 6), Quaternion(), 0.5, "env"),
            ],
            7,
        ),
        7,
    )


def random_demos(rng, n, E=7, T=25):
    out = []
    for _ in range(E):
        d = np.cumsum(rng.normal(0, 0.2, (T, n)), axis=0) + rng.normal(0, 2, n)
        if n == 7:  # unit quaternions
            d[:, 3:] /= np.linalg.norm(d[:, 3:], axis=1, keepdims=True)
        out.append(d)
    return out


def near_demos(rng, demos, every, sigma=0.3, far=0):
    """Queries: every `every`-th demo state plus N(0, σ) noise, then `far` queries
    N(0, 6) (far from all demos)."""
    flat = np.concatenate(demos)[::every]
    near = flat + rng.normal(0, sigma, flat.shape)
    return np.concatenate([near, rng.normal(0, 6, (far, flat.shape[1]))]) if far else near


@needs_numba
@pytest.mark.parametrize("name, metric, n", list(metrics()), ids=[m[0] for m in metrics()])
@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_brute_agrees_with_numpy(rng, name, metric, n, projection):
    demos = random_demos(rng, n)
    kw = dict(k=3, metric=metric, actuated=[0, 1], projection=projection)
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    fast = GPIPolicy(backend="brute", **kw).fit(demos)
    X = near_demos(rng, demos, 7)
    if n == 7:
        X[:, 3:] /= np.linalg.norm(X[:, 3:], axis=1, keepdims=True)
    assert np.allclose(fast.act_batch(X), ref.act_batch(X), atol=1e-9)
    for x in X[:10]:
        a, b = ref.explain(x), fast.explain(x)
        assert np.array_equal(a["demo"], b["demo"])
        for key in ("index", "distance", "weight", "progression", "attraction"):
            assert np.allclose(a[key], b[key], atol=1e-7), key


TREE_METRICS = [m for m in metrics() if m[0] in ("euclidean", "pusht-like")]


@pytest.mark.parametrize("name, metric, n", TREE_METRICS, ids=[m[0] for m in TREE_METRICS])
@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_tree_agrees_with_numpy(rng, name, metric, n, projection):
    demos = random_demos(rng, n, E=12, T=40)
    kw = dict(k=3, metric=metric, actuated=[0, 1], projection=projection)
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    tree = GPIPolicy(backend="tree", **kw).fit(demos)
    X = near_demos(rng, demos, 5, far=20)
    a, b = ref.query(X), tree.query(X)
    assert np.array_equal(a.demo, b.demo)
    assert np.allclose(a.index, b.index) and np.allclose(a.distance, b.distance)
    assert np.allclose(a.action, b.action, atol=1e-12)
    mask = rng.uniform(size=(len(X), ref.demos_.n_states)) < 0.3  # sparse masks force refetches
    assert np.allclose(ref.query(X, mask).action, tree.query(X, mask).action, atol=1e-12)


def test_ann_recall_is_high_and_its_answers_are_real_demo_points(rng):
    pytest.importorskip("hnswlib")
    name, metric, n = next(m for m in metrics() if m[0] == "pusht-like")
    demos = random_demos(rng, n, E=30, T=60)
    kw = dict(k=3, metric=metric, actuated=[0, 1], projection="curve")
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    ann = GPIPolicy(backend="ann", **kw).fit(demos)
    X = near_demos(rng, demos, 9)
    a, b = ref.query(X), ann.query(X)
    recall = np.mean([len(set(u) & set(v)) / 3 for u, v in zip(a.demo, b.demo)])
    assert recall >= 0.95  # measured here; the benchmark reports it per demo-set size
    same = np.all(a.demo == b.demo, axis=1)
    assert np.allclose(a.action[same], b.action[same], atol=1e-12)
    # whatever it returns is an exact distance to a real point of that demo
    assert np.all(b.distance >= a.distance[:, :1] - 1e-12)
    again = GPIPolicy(backend="ann", **kw).fit(demos)  # fixed seed, one thread
    assert np.array_equal(again.query(X).action, b.action)


def test_tree_refuses_metrics_it_cannot_bound(rng):
    name, metric, n = next(m for m in metrics() if m[0] == "quaternion")
    with pytest.raises(ValueError, match="backend 'tree': metric term 'q'"):
        GPIPolicy(backend="tree", metric=metric, actuated=[0, 1]).fit(random_demos(rng, n))


@needs_numba
def test_brute_respects_masks(rng):
    demos = random_demos(rng, 3)
    ref = GPIPolicy(backend="numpy").fit(demos)
    fast = GPIPolicy(backend="brute").fit(demos)
    X = rng.normal(0, 2, (4, 3))
    mask = rng.uniform(size=(4, ref.demos_.n_states)) < 0.5
    assert np.allclose(ref.query(X, mask).action, fast.query(X, mask).action, atol=1e-9)


def test_backend_names():
    with pytest.raises(ValueError, match="backend: expected one of"):
        GPIPolicy(backend="gpu").fit([np.zeros((3, 2))])
    assert resolve_backend("numpy") == "numpy"
    assert resolve_backend("auto") in ("numpy", "brute", "blocks")


@needs_numba
def test_backend_survives_save_load(tmp_path, rng):
    p = GPIPolicy(backend="brute").fit(random_demos(rng, 3))
    p.save(tmp_path / "p.npz")
    q = GPIPolicy.load(tmp_path / "p.npz")
    assert q.backend_ == "brute"
    X = rng.normal(0, 2, (5, 3))
    assert np.array_equal(p.act_batch(X), q.act_batch(X))


BLOCK_METRICS = [m for m in metrics() if m[0] in ("euclidean", "pusht-like", "quaternion")]


def wrapping_demos(rng, E=10, T=40):
    """pusht-like 5-D demos whose angle crosses ±π often (the boxes must unwrap)."""
    out = []
    for _ in range(E):
        d = np.cumsum(rng.normal(0, 0.2, (T, 5)), axis=0) + rng.normal(0, 2, 5)
        d[:, 4] = np.mod(np.pi + np.cumsum(rng.normal(0, 0.4, T)), 2 * np.pi) - np.pi
        out.append(d)
    return out


@needs_numba
@pytest.mark.parametrize("name, metric, n", BLOCK_METRICS, ids=[m[0] for m in BLOCK_METRICS])
@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_blocks_agree_with_numpy_bit_for_bit_on_the_search(rng, name, metric, n, projection):
    demos = wrapping_demos(rng) if n == 5 else random_demos(rng, n, E=12, T=40)
    kw = dict(k=3, metric=metric, actuated=[0, 1], projection=projection)
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    fast = GPIPolicy(backend="blocks", **kw).fit(demos)
    X = near_demos(rng, demos, 3, far=20)
    if n == 7:
        X[:, 3:] /= np.linalg.norm(X[:, 3:], axis=1, keepdims=True)
    a, b = ref.query(X), fast.query(X)
    # the same demos, points and distances: the same code for the distances (a
    # quaternion term's compiled dot product sums in another order: last-bit equal)
    assert np.array_equal(a.demo, b.demo)
    if name == "quaternion":  # and the numpy solver's bracket on a slerp is its own
        assert np.allclose(a.index, b.index, rtol=0, atol=1e-7)
        assert np.allclose(a.distance, b.distance, rtol=1e-12, atol=1e-12)
    else:
        assert np.array_equal(a.index, b.index, equal_nan=True)
        assert np.array_equal(a.distance, b.distance)
    assert np.allclose(a.action, b.action, atol=1e-12)
    for x in X[:8]:
        ea, eb = ref.explain(x), fast.explain(x)
        for key in ea:
            assert np.allclose(ea[key], eb[key], atol=1e-12), key
    # batched equals single, and the one-call act path equals the general one
    single = np.array([fast.act(x) for x in X[:10]])
    assert np.array_equal(single, fast.act_batch(X[:10]))
    assert np.array_equal(fast.act_batch(X), fast.query(X).action)
    with pytest.raises(ValueError, match="x: contains NaN"):
        fast.act(np.full(n, np.nan))


@needs_numba
def test_blocks_respect_every_kind_of_restriction(rng):
    name, metric, n = BLOCK_METRICS[1]
    demos = wrapping_demos(rng, E=8, T=30)
    kw = dict(k=3, metric=metric, actuated=[0, 1], projection="curve")
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    fast = GPIPolicy(backend="blocks", **kw).fit(demos)
    X = near_demos(rng, demos, 11, sigma=0.2)
    B, N, E = len(X), ref.demos_.n_states, ref.demos_.n_episodes
    state_mask = rng.uniform(size=(B, N)) < 0.4
    demo_mask = rng.uniform(size=(B, E)) < 0.5
    demo_mask[:, 0] = True
    nearest = ref.query(X).index + ref.demos_.starts[ref.query(X).demo]
    exclude = np.c_[np.rint(nearest).astype(np.int64), np.full((B, 2), -1)]
    for kw in (
        dict(state_mask=state_mask),
        dict(demo_mask=demo_mask),
        dict(exclude=exclude),
        dict(state_mask=state_mask, demo_mask=demo_mask, exclude=exclude),
    ):
        mask = kw.pop("state_mask", None)
        a, b = ref.query(X, mask, **kw), fast.query(X, mask, **kw)
        assert np.array_equal(a.demo, b.demo) and np.array_equal(a.index, b.index, equal_nan=True)
        assert np.allclose(a.action, b.action, atol=1e-12)
    # a restriction leaving one demo: K shrinks to 1 for the batch, as numpy does
    one = np.zeros((B, E), bool)
    one[:, 2] = True
    assert fast.query(X, demo_mask=one).demo.shape == (B, 1)
    assert np.all(fast.query(X, demo_mask=one).demo == 2)
    with pytest.raises(ValueError, match=r"excludes every\s+demo state"):
        fast.query(X, demo_mask=np.zeros((B, E), bool))
    with pytest.raises(ValueError, match="demo_mask: expected shape"):
        fast.query(X, demo_mask=np.ones((B, E + 1), bool))


@needs_numba
def test_block_boxes_hold_their_states_and_segments(rng):
    from gpi.search import BlockIndex, MetricProgram

    name, metric, n = BLOCK_METRICS[1]
    policy = GPIPolicy(backend="numpy", metric=metric, actuated=[0, 1]).fit(wrapping_demos(rng))
    d = policy.demos_
    index = BlockIndex(MetricProgram(policy.metric_), d.states.T.copy(), d.starts, d.ends, block=5)
    # every leaf's box, and every box above it, is at distance 0 from each of its
    # block's states and from points along the segments leaving them
    parent = {}
    for i, c in enumerate(index.node_child):
        if c >= 0:
            parent[c] = parent[c + 1] = i
    lo, hi = index.node_box[:, :n].astype(float), index.node_box[:, n:].astype(float)
    for leaf in np.flatnonzero(index.node_child < 0):
        blk = -1 - index.node_child[leaf]
        s, e = index.block_start[blk], index.block_end(blk, d.ends)
        end = d.ends[index.block_demo[blk]]
        S = d.states.astype(np.float64)  # as the kernels read them
        pts = [S[j] for j in range(s, e)]
        for j in range(s, min(e, end - 1)):
            for t in (0.25, 0.5, 0.75, 1.0):
                pts.append(policy.metric_.interpolate(S[j], S[j + 1], t))
        node = leaf
        while True:
            for p in pts:
                inside = np.all(p[:4] >= lo[node, :4] - 1e-9)
                inside &= np.all(p[:4] <= hi[node, :4] + 1e-9)
                arc = np.mod(p[4] - lo[node, 4], 2 * np.pi) <= hi[node, 4] - lo[node, 4] + 1e-9
                assert inside and arc
            if node == 0:
                break
            node = parent[node]


def test_blocks_refuses_metrics_without_box_bounds(rng):
    name, metric, n = next(m for m in metrics() if m[0] == "axial+cosine")
    with pytest.raises(ValueError, match="backend 'blocks': needs Euclidean, angle and quat"):
        GPIPolicy(backend="blocks", metric=metric, actuated=[0, 1]).fit(random_demos(rng, n))


@needs_numba
@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_blocks_bound_quaternion_terms_exactly_through_sign_flips(rng, projection):
    """Quaternion states whose sign flips along the demos (q ≡ −q, as simulators
    report them), rotating fast enough that the arcs between states bulge out of
    their ends' box; the quaternion is a robot term an action drives, so the
    compiled composition's log-map pull is checked too (against the numpy one)."""
    metric = StateMetric(
        [
            Term("p", (0, 1, 2), Euclidean(), 1.0, "robot"),
            Term("q", (3, 4, 5, 6), Quaternion(), 0.3, "robot"),
            Term("o", (7, 8), Euclidean(), 0.5, "env"),
        ],
        9,
    )
    demos = []
    for _ in range(15):
        d = np.cumsum(rng.normal(0, 0.15, (50, 9)), axis=0) + rng.normal(0, 1, 9)
        d[:, 3:7] = np.cumsum(rng.normal(0, 0.3, (50, 4)), axis=0) + rng.normal(0, 1, 4)
        d[:, 3:7] /= np.linalg.norm(d[:, 3:7], axis=1, keepdims=True)
        d[:, 3:7] *= np.where(rng.uniform(size=50) < 0.3, -1.0, 1.0)[:, None]
        demos.append(d)
    kw = dict(k=3, metric=metric, actuated=[0, 1, 2, 3, 4, 5, 6], projection=projection)
    ref = GPIPolicy(backend="numpy", **kw).fit(demos)
    fast = GPIPolicy(backend="blocks", **kw).fit(demos)
    X = near_demos(rng, demos, 3, sigma=0.2, far=10)
    X[:, 3:7] /= np.linalg.norm(X[:, 3:7], axis=1, keepdims=True)
    a, b = ref.query(X), fast.query(X)
    assert np.array_equal(a.demo, b.demo)
    # the numpy solver brackets on its own: κ may differ where d is flat along the arc
    assert np.allclose(a.index, b.index, rtol=0, atol=1e-6)
    assert np.allclose(a.distance, b.distance, rtol=1e-13, atol=1e-13)
    c = GPIPolicy(backend="brute", **kw).fit(demos).query(X)  # the compiled exhaustive pass
    assert np.array_equal(c.demo, b.demo) and np.array_equal(c.index, b.index)
    assert np.array_equal(c.distance, b.distance)
    assert np.allclose(a.attraction, b.attraction, atol=1e-12)
    assert np.allclose(a.action, b.action, atol=1e-12)
    assert np.array_equal(fast.act_batch(X), fast.query(X).action)


@needs_numba
def test_blocks_use_small_blocks_where_demos_overlap_densely_and_stay_exact(rng):
    """Many near copies of a few paths (as generated demos are): the index measures
    the density and cuts blocks of 4 states; sparse demos keep 10; both exact."""
    from gpi.search.blocks import BLOCK, DENSE_BLOCK

    name, metric, n = BLOCK_METRICS[1]
    base = wrapping_demos(rng, E=3, T=60)
    dense = [b + rng.normal(0, 0.01, b.shape) for b in base for _ in range(15)]
    for d in dense:  # keep the angle coordinate on the circle
        d[:, 4] = np.mod(d[:, 4] + np.pi, 2 * np.pi) - np.pi
    sparse = wrapping_demos(rng, E=12, T=60)
    kw = dict(k=3, metric=metric, actuated=[0, 1], projection="curve")
    for demos, block in ((dense, DENSE_BLOCK), (sparse, BLOCK)):
        fast = GPIPolicy(backend="blocks", **kw).fit(demos)
        assert fast.index_.tree.block == block, fast.index_.density_
        ref = GPIPolicy(backend="numpy", **kw).fit(demos)
        X = near_demos(rng, demos, 5, sigma=0.05)
        a, b = ref.query(X), fast.query(X)
        assert np.array_equal(a.demo, b.demo)
        assert np.array_equal(a.index, b.index, equal_nan=True)
        assert np.array_equal(a.distance, b.distance)
    # adding demos rebuilds the index and measures again
    grown = GPIPolicy(backend="blocks", **kw).fit(sparse).add(dense)
    assert grown.index_.tree.block == DENSE_BLOCK


SPLIT_CANDIDATES = 8


def _reference_tree(lo, hi, weights):
    """The tree split node by node (the builder before it went level by level):
    (boxes (n_nodes, 2n) in float64, children)."""
    n, nb = lo.shape
    centres = 0.5 * (lo + hi)
    boxes, child = [], []
    queue = [np.arange(nb)]
    head = 0
    while head < len(queue):
        ids = queue[head]
        head += 1
        boxes.append(np.concatenate([lo[:, ids].min(axis=1), hi[:, ids].max(axis=1)]))
        if ids.size == 1:
            child.append(-1 - int(ids[0]))
            continue
        c = centres[:, ids]
        mid = ids.size // 2
        best, best_ids = np.inf, None
        candidates = np.flatnonzero(weights)
        if candidates.size > SPLIT_CANDIDATES:
            # high-dimensional states: try only the coordinates along which the
            # centres spread most (the split is a heuristic; search stays exact)
            spread = weights[candidates] * (c[candidates].max(axis=1) - c[candidates].min(axis=1))
            candidates = candidates[np.argsort(-spread, kind="stable")[:SPLIT_CANDIDATES]]
        for f in candidates:  # the median split whose two boxes are smallest
            o = ids[np.argsort(c[f], kind="stable")]
            a, z = o[:mid], o[mid:]
            cost = np.sum(weights * (hi[:, a].max(axis=1) - lo[:, a].min(axis=1))) + np.sum(
                weights * (hi[:, z].max(axis=1) - lo[:, z].min(axis=1))
            )
            if cost < best:
                best, best_ids = cost, o
        ids = best_ids
        child.append(len(queue))
        queue += [ids[:mid], ids[mid:]]
    return np.array(boxes), np.array(child, np.int32)


@pytest.mark.parametrize("dim, nb", [(5, 1), (5, 2), (5, 3), (5, 2000), (12, 1500), (40, 800)])
def test_tree_built_level_by_level_is_the_node_by_node_tree(rng, dim, nb):
    from gpi.search.blocks import _SPLIT_CANDIDATES, _build_tree

    assert _SPLIT_CANDIDATES == SPLIT_CANDIDATES
    lo = rng.normal(size=(dim, nb))
    lo[:, : nb // 3] = np.round(lo[:, : nb // 3], 1)  # ties between splits too
    hi = lo + rng.uniform(0, 0.5, size=(dim, nb))
    weights = rng.uniform(0.1, 2.0, dim)
    weights[min(3, dim - 1)] = 0.0  # an unweighted coordinate is never split on
    box, child = _build_tree(lo, hi, weights)
    want_box, want_child = _reference_tree(lo, hi, weights)
    np.testing.assert_array_equal(child, want_child)
    assert np.all(box[:, :dim] <= want_box[:, :dim]) and np.all(box[:, dim:] >= want_box[:, dim:])
    np.testing.assert_array_equal(box, _outward32(want_box, dim))


def _outward32(box, n):
    b32 = box.astype(np.float32)
    low, high = b32[:, :n], b32[:, n:]
    low = np.where(low > box[:, :n], np.nextafter(low, np.float32(-np.inf)), low)
    high = np.where(high < box[:, n:], np.nextafter(high, np.float32(np.inf)), high)
    return np.concatenate([low, high], axis=1)
