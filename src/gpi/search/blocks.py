"""The "blocks" backend: exact nearest-demo search by branch and bound on bounding boxes.

A demo is a curve, so consecutive states are close: cut each demo into
blocks of `block` consecutive states and keep, per block, the box holding
its states *and the segments* leaving them (the next block's first state
included; angle coordinates unwrapped along the block, so a segment that
crosses ±π stays inside its box). A binary tree over the blocks, split by
place, holds at each node the union of its blocks' boxes.

For a sum of weighted norms, the distance from the query to a box, term by
term (per coordinate: the gap to the interval; on a circle, to the arc), is
a lower bound of the distance to anything in it. The search walks the tree
best first (the pending node of least bound, then down its nearer child),
and skips every node whose bound exceeds τ, the K-th best per-demo distance
so far; it ends when the least pending bound does. Every state or segment point left
out is then farther than the K-th best demo, so the K best demos, their
nearest states and every segment the curve projection must solve are
exactly those of the exhaustive search (same code for the distances, so the
same bits; tested against "numpy" and "brute"). The curve projection then
solves those segments nearest bound first and stops at the first bound past
the K-th best distance on the curves.

Cost grows with the number of boxes near the query, not with N. Where many
demos pass close to each other (e.g. PushT with the demonstrations GPI
generated for itself: the nearest other demo is a few percent of a block's
box away), 10-state boxes overlap so much that the search opens many of
them; the index measures that at build time and then uses blocks of 4
states (tighter boxes, more of them). Either way the results are the same.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from gpi.search.base import CompiledIndex, SearchIndex, finish
from gpi.search.program import ANGLE, QUAT, MetricProgram

__all__ = ["BlockIndex", "BlocksIndex"]

# coordinates tried per tree split (all of them up to this many)
_SPLIT_CANDIDATES = 8
# states per block; and for dense demos (below), where the median distance from a demo
# state to the nearest other demo is under DENSE_RATIO of the median leaf box size
# (measured on PushT: human demos 0.26, synthetic random walks 0.6-0.95, human +
# generated 0.02-0.04; blocks of 4 were 1.3x faster at 133k states and 2x at 257k,
# while sparse sets were slower with small blocks)
BLOCK = 10
DENSE_BLOCK = 4
DENSE_RATIO = 0.1
_PROBE_STATES = 256


class BlocksIndex(CompiledIndex, SearchIndex):
    """The "blocks" backend: `BlockIndex` and the compiled branch and bound."""

    name = "blocks"

    def __init__(self, metric, demos, F, projection, program: MetricProgram):
        super().__init__(metric, demos, F, projection)
        self._compiled(program)
        self._build(program, BLOCK)
        self.density_ = self._density(program)
        if self.density_ < DENSE_RATIO:
            self._build(program, DENSE_BLOCK)

    def _build(self, program: MetricProgram, block: int) -> None:
        d = self.demos
        self.tree = BlockIndex(program, self.F, d.starts, d.ends, block=block)
        t = self.tree
        # per block its longest segment (the curve phase's first filter)
        self.block_length = self.kernels.block_lengths(self.F, t.block_start, t.block_demo,
                                                       d.ends, t.block, *self.program)  # fmt: skip
        # what every call passes: the states, the index, the demo bounds, block lengths
        self._args = (self.F, *t.arrays, d.starts, d.ends, t.block, self.block_length)

    def _density(self, program: MetricProgram) -> float:
        """Median distance from demo states (up to 256, spread over the set) to the
        nearest state of another demo, over the median leaf box size; inf for one demo."""
        d = self.demos
        if d.n_episodes < 2:
            return float("inf")
        N = self.F.shape[1]
        j = np.unique(np.linspace(0, N - 1, min(_PROBE_STATES, N)).astype(np.int64))
        mask = np.ones((j.size, d.n_episodes), bool)
        mask[np.arange(j.size), np.searchsorted(d.ends, j, side="right")] = False
        X = np.ascontiguousarray(self.F[:, j].T, dtype=np.float64)
        _, _, dist, _ = self.kernels.block_rows(X, *self._args, _NO_MASK, mask, _NO_EXCLUDE, 1,
                                                False, *self.program, self.n_cuts,
                                                _NO_ORDER, _NO_TAU)  # fmt: skip
        near = dist[:, 0][np.isfinite(dist[:, 0])]
        tree = self.tree
        box = tree.node_box[tree.node_child < 0].astype(np.float64)
        n = box.shape[1] // 2
        span = box[:, n:] - box[:, :n]
        size = np.zeros(box.shape[0])
        for t, kind in enumerate(program.kinds):
            cols = program.idx[program.ptr[t] : program.ptr[t + 1]]
            part = span[:, cols]
            if kind == ANGLE:  # an arc is at most half the circle away
                part = np.minimum(part, 0.5 * float(program.periods[t]))
            size += float(program.weights[t]) * np.sqrt(np.sum(part * part, axis=1))
        scale = float(np.median(size)) if size.size else 0.0
        if near.size == 0 or scale <= 0:
            return float("inf")
        return float(np.median(near)) / scale

    @property
    def nbytes(self) -> int:
        return self.tree.nbytes + self.block_length.nbytes

    @staticmethod
    def _restriction_arrays(restriction):
        """The restriction as the kernels take it, and whether it restricts nothing."""
        r = restriction
        if r is None:
            return _NO_MASK, _NO_MASK, _NO_EXCLUDE, True
        smask = _NO_MASK if r.state_mask is None else r.state_mask
        dmask = _NO_MASK if r.demo_mask is None else r.demo_mask
        excl = _NO_EXCLUDE if r.exclude is None else r.exclude
        return smask, dmask, excl, smask is _NO_MASK and dmask is _NO_MASK and excl is _NO_EXCLUDE

    def _search(self, X, K, restriction):
        X = np.ascontiguousarray(X, dtype=np.float64)
        smask, dmask, excl, free = self._restriction_arrays(restriction)
        # restricted rows start from no neighbour's bound (the kernel chains only
        # unrestricted batches): no order to compute for them
        order = batch_order(X) if free else _NO_ORDER
        demo, flat, dist, _ = self.kernels.block_rows(X, *self._args, smask, dmask, excl, K,
                                                      self.curve, *self.program,
                                                      self.n_cuts, order, _NO_TAU)  # fmt: skip
        return demo, flat, dist

    def query(self, X, k, restriction, flows, threads=1):
        if self.composition is None or flows is None:
            return super().query(X, k, restriction, flows, threads)
        X = np.ascontiguousarray(X, dtype=np.float64)
        K = int(min(k, self.demos.n_episodes))
        smask, dmask, excl, free = self._restriction_arrays(restriction)

        def run(rows, order):  # the search and its composition in one compiled call
            return self.kernels.query(_rows_of(X, rows), *self._args, _rows_of(smask, rows),
                                      _rows_of(dmask, rows), _rows_of(excl, rows), K,
                                      self.curve, *flows, *self.program, self.n_cuts,
                                      self.composition, order)  # fmt: skip

        action, status, *out = _in_chunks(run, X, free, threads)
        if status == 2:
            raise ValueError("X: contains NaN or inf")
        demo, flat, dist, weight, point, prog, attr = finish(*out)
        return demo, flat, dist, (weight, point, prog, attr, action)

    def act(self, X, k, flows, threads=1):
        if self.composition is None or flows is None:
            return None
        X = np.ascontiguousarray(X, dtype=np.float64)
        K = int(min(k, self.demos.n_episodes))

        def run(rows, order):
            return self.kernels.act(_rows_of(X, rows), *self._args, K,
                                    self.curve, *flows, *self.program, self.n_cuts,
                                    self.composition, order)  # fmt: skip

        action, status = _in_chunks(run, X, True, threads)
        if status == 2:
            raise ValueError("X: contains NaN or inf")
        return action if status == 0 else None


# rows per thread below which a batch runs on one (a thread's start costs ~50 µs)
_ROWS_PER_THREAD = 64
_pools: dict[int, ThreadPoolExecutor] = {}


def _rows_of(a: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
    """Rows `rows` of a per-row array (all of them for None; an empty "none"
    restriction as it is)."""
    return a if rows is None or a.shape[0] == 0 else a[rows]


def _in_chunks(run, X: np.ndarray, free: bool, threads: int) -> tuple:
    """`run(rows, order)` (a compiled call returning (B, …) arrays and a status) over
    the rows of X, on up to `threads` threads: unrestricted rows in locality order
    (`batch_order`), cut into contiguous runs of it, so each thread's rows still
    chain their bounds; every row's answer is the same for any cut (a bound at or
    above the true one changes nothing returned). The kernels release the GIL."""
    B = X.shape[0]
    n = min(int(threads), B // _ROWS_PER_THREAD)
    order = batch_order(X) if free else _NO_ORDER
    if n <= 1:
        return run(None, order)
    rows = order if order.size else np.arange(B)
    parts = np.array_split(rows, n)
    pool = _pools.get(n)
    if pool is None:
        pool = _pools[n] = ThreadPoolExecutor(n, thread_name_prefix="gpi-search")
    results = list(pool.map(lambda r: run(r, _NO_ORDER), parts))
    status = max(int(res[1]) for res in results)
    outs = []
    for i in range(len(results[0])):
        if i == 1:
            outs.append(status)
            continue
        first = results[0][i]
        whole = np.empty((B,) + first.shape[1:], first.dtype)
        for r, res in zip(parts, results):
            whole[r] = res[i]
        outs.append(whole)
    return tuple(outs)


_NO_MASK = np.zeros((0, 0), bool)  # "no restriction", as the compiled kernels take it
_NO_ORDER = np.zeros(0, np.int64)  # rows as given
_NO_TAU = np.zeros(0)  # no initial bound: the previous row's answer gives one
_ORDER_BITS = 10  # per coordinate of the Z-order code
_ORDER_DIMS = 6  # coordinates in the code (the most spread ones)


def batch_order(X: np.ndarray) -> np.ndarray:
    """An order of the rows of X that keeps near rows together (Z-order of the rows'
    coordinates, each scaled to its range in the batch; the most spread first), so
    that each query's search can start from the bound its predecessor's answer
    gives (`kernels.search`). Only the speed depends on it; rows of one and two
    queries run as given."""
    B = X.shape[0]
    if B < 3:
        return _NO_ORDER
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = hi - lo
    if not np.all(np.isfinite(span)):
        return _NO_ORDER  # NaN or inf: said by the search
    cols = np.argsort(-span, kind="stable")[:_ORDER_DIMS]
    cols = cols[span[cols] > 0]
    if cols.size == 0:
        return _NO_ORDER
    top = (1 << _ORDER_BITS) - 1
    q = ((X[:, cols] - lo[cols]) / span[cols] * top).astype(np.int64)
    code = np.zeros(B, np.int64)
    d = cols.size
    for bit in range(_ORDER_BITS - 1, -1, -1):
        for c in range(d):
            code = (code << 1) | ((q[:, c] >> bit) & 1)
    return np.argsort(code, kind="stable")


_NO_EXCLUDE = np.zeros((0, 0), np.int64)


class BlockIndex:
    """A tree of boxes over blocks of consecutive demo states in F (n, N).

    Blocks: `block_start` and `block_demo` (int32): block i holds states
    [start, min(start + block, end of its demo)). Tree: a binary split of the
    blocks by place (at the median of the box centres, along the coordinate
    whose split leaves the smallest metric-weighted boxes), node 0 the root;
    `node_box` (n_nodes, 2n) float32 [lo, hi] rounded outward, `node_child`
    (n_nodes,): the left child (the right one follows it), or −1 − block for
    a leaf, which holds one block.
    """

    def __init__(
        self,
        program: MetricProgram,
        F: np.ndarray,
        starts: np.ndarray,
        ends: np.ndarray,
        block: int = BLOCK,
    ):
        if not program.fusable:
            raise ValueError(
                "backend 'blocks': needs a metric of Euclidean, angle and quaternion terms "
                "(box bounds); use 'brute' or 'numpy' for this metric"
            )
        if block < 1:
            raise ValueError(f"block: expected >= 1 states per block, got {block!r}")
        n = F.shape[0]
        lens = ends - starts
        nb = (lens + block - 1) // block
        demo = np.repeat(np.arange(starts.size), nb)
        first = np.repeat(np.cumsum(nb) - nb, nb)
        bstart = starts[demo] + (np.arange(demo.size) - first) * block
        bend = np.minimum(bstart + block, ends[demo])
        lo, hi = _block_boxes(program, F, bstart, bend, ends[demo])
        if F.shape[1] >= 2**31:
            raise ValueError("backend 'blocks': at most 2**31 - 1 demo states")
        self.block = int(block)
        self.block_start = bstart.astype(np.int32)
        self.block_demo = demo.astype(np.int32)
        self.node_box, self.node_child = _build_tree(lo, hi, _coordinate_weights(program, n))

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """In the order `block_search_kernel` takes them."""
        return (self.block_start, self.block_demo, self.node_box, self.node_child)

    def block_end(self, i: int, ends: np.ndarray) -> int:
        """One past the last state of block i."""
        return int(min(self.block_start[i] + self.block, ends[self.block_demo[i]]))

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays))


def _block_boxes(program, F, bstart, bend, demo_end):
    """Per block (n, n_blocks) lo and hi over its states and the next one (the
    segments leaving the block); angles unwrapped along the block."""
    n = F.shape[0]
    last = np.minimum(bend, demo_end - 1)  # inclusive
    count = last - bstart + 1
    take = _ranges(bstart, last + 1)
    offs = np.concatenate([[0], np.cumsum(count)[:-1]])
    periods, quats = {}, {}
    for t, kind in enumerate(program.kinds):
        if kind == ANGLE:
            for c in range(program.ptr[t], program.ptr[t + 1]):
                periods[int(program.idx[c])] = float(program.periods[t])
        if kind == QUAT:
            quats.update(_quaternion_values(F, program.coords(t), bstart, last, take, count))
    lo = np.empty((n, bstart.size))
    hi = np.empty((n, bstart.size))
    for f in range(n):
        row = F[f].astype(np.float64)
        if f in quats:
            values = quats[f]
            lo[f] = np.min([np.minimum.reduceat(v, offs) for v in values], axis=0)
            hi[f] = np.max([np.maximum.reduceat(v, offs) for v in values], axis=0)
            continue
        if f in periods:
            # u_{j+1} = u_j − wrap(F_j − F_{j+1}): the geodesic interpolation
            # a − s·wrap(a − b) stays inside [min u, max u] (mod the period)
            p = periods[f]
            step = -(np.mod(row[:-1] - row[1:] + 0.5 * p, p) - 0.5 * p)
            cum = np.concatenate([[0.0], np.cumsum(step)])
            vals = row[bstart].repeat(count) + (cum[take] - cum[bstart].repeat(count))
        else:
            vals = row[take]
        lo[f] = np.minimum.reduceat(vals, offs)
        hi[f] = np.maximum.reduceat(vals, offs)
    return lo, hi


def _quaternion_values(F, coords, bstart, last, take, count) -> dict[int, list[np.ndarray]]:
    """Per coordinate of a quaternion term, the values a block's box must hold (at the
    positions `take`): each state, signed along the block so that consecutive ones
    agree (q ≡ −q, and the bound is on |⟨x, q⟩|), and the ends of each segment's arc
    scaled by r = 1 / cos(θ/2). The slerp p = wa·a + wb·b (b sign-aligned) has
    wa, wb ≥ 0 and 1 ≤ wa + wb ≤ r, so every coordinate of p lies between those of
    a, b, r·a and r·b: the arcs between the states stay in the box."""
    Q = np.stack([F[f].astype(np.float64) for f in coords], axis=1)  # (N, 4)
    dot = np.sum(Q[:-1] * Q[1:], axis=1)
    flip = np.where(dot < 0, -1.0, 1.0)
    sigma = np.concatenate([[1.0], np.cumprod(flip)])  # chain signs: σ_{j+1}·q_{j+1} ≈ σ_j·q_j
    theta = np.arccos(np.minimum(np.abs(dot), 1.0))
    r = np.concatenate([1.0 / np.cos(0.5 * theta), [1.0]])
    block_sign = np.repeat(sigma[bstart], count)  # each block starts from its raw state
    u = (sigma[take] * block_sign)[:, None] * Q[take]
    nxt = np.minimum(take + 1, Q.shape[0] - 1)
    u_next = (sigma[nxt] * block_sign)[:, None] * Q[nxt]
    # a segment j -> j + 1 lies in the block when j is before the block's last state
    seg = take < np.repeat(last, count)
    scale = np.where(seg, r[take], 1.0)[:, None]
    ends = [u, scale * u, np.where(seg[:, None], scale * u_next, u)]
    return {f: [v[:, i] for v in ends] for i, f in enumerate(coords)}


def _build_tree(lo, hi, weights):
    """Binary tree over blocks: boxes (n_nodes, 2n) float32 rounded outward, children.

    Nodes in breadth-first order, node 0 the root holding every block; a node's
    children are its blocks split at the median along the coordinate (of the
    weighted ones, or the _SPLIT_CANDIDATES along which the box centres spread
    most) whose two halves' boxes are smallest. Built a level at a time, every
    node of a level at once (the same tree as splitting node by node)."""
    n, nb = lo.shape
    centres = 0.5 * (lo + hi)
    candidates = np.flatnonzero(weights)
    boxes, child = [], []
    ids = np.arange(nb)  # the level's blocks, node after node
    sizes = np.array([nb])
    n_done = 0  # nodes in the levels before this one
    while sizes.size:
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        low = np.minimum.reduceat(lo[:, ids], starts, axis=1)
        high = np.maximum.reduceat(hi[:, ids], starts, axis=1)
        boxes.append(np.concatenate([low, high]).T)
        inner = sizes > 1
        first_child = n_done + sizes.size + 2 * (np.cumsum(inner) - inner)
        child.append(np.where(inner, first_child, -1 - ids[starts]))
        n_done += sizes.size
        if not inner.any():
            break
        keep = np.repeat(inner, sizes)
        ids, sizes = ids[keep], sizes[inner]
        node = np.repeat(np.arange(sizes.size), sizes)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        mid = sizes // 2
        halves = np.stack([starts, starts + mid], axis=1).ravel()
        if candidates.size > _SPLIT_CANDIDATES:
            # high-dimensional states: per node, the coordinates along which the centres
            # spread most (the split is a heuristic; search stays exact)
            c = centres[candidates][:, ids]
            spread = weights[candidates][:, None] * (
                np.maximum.reduceat(c, starts, axis=1) - np.minimum.reduceat(c, starts, axis=1)
            )
            tried = candidates[np.argsort(-spread, axis=0, kind="stable")[:_SPLIT_CANDIDATES]]
        else:
            tried = np.repeat(candidates[:, None], sizes.size, axis=1)
        orders, costs = [], []
        for r in range(tried.shape[0]):  # the median split of each node along its r-th try
            key = centres[tried[r][node], ids]
            order = np.lexsort((key, node))  # stable: ties keep their order
            o = ids[order]
            ext = np.maximum.reduceat(hi[:, o], halves, axis=1) - np.minimum.reduceat(
                lo[:, o], halves, axis=1
            )
            w_ext = weights[:, None] * ext
            orders.append(order)
            costs.append(_column_sums(w_ext[:, 0::2]) + _column_sums(w_ext[:, 1::2]))
        best = np.argmin(np.array(costs), axis=0)  # the first of equal costs
        ids = ids[np.array(orders)[best[node], np.arange(ids.size)]]
        sizes = np.stack([mid, sizes - mid], axis=1).ravel()
    box = np.concatenate(boxes)
    with np.errstate(over="ignore"):  # beyond float32: inf, then rounded inward below
        box32 = box.astype(np.float32)
    # float32 boxes that still hold every point: lo rounded down, hi up
    low, high = box32[:, :n], box32[:, n:]
    low = np.where(low > box[:, :n], np.nextafter(low, np.float32(-np.inf)), low)
    high = np.where(high < box[:, n:], np.nextafter(high, np.float32(np.inf)), high)
    return np.ascontiguousarray(np.concatenate([low, high], axis=1)), np.concatenate(child).astype(
        np.int32
    )


def _column_sums(t: np.ndarray) -> np.ndarray:
    """Each column's sum in the order np.sum adds a short vector (the first element,
    plus the rest added one by one), so that ties between splits fall as they did
    node by node."""
    if t.shape[0] == 1:
        return t[0].copy()
    rest = t[1].copy()
    for row in t[2:]:
        rest = rest + row
    return t[0] + rest


def _coordinate_weights(program: MetricProgram, n: int) -> np.ndarray:
    w = np.zeros(n)
    for t in range(program.kinds.size):
        w[program.idx[program.ptr[t] : program.ptr[t + 1]]] = program.weights[t]
    return w


def _ranges(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Concatenation of arange(a_i, b_i)."""
    lens = b - a
    offs = np.repeat(a - (np.cumsum(lens) - lens), lens)
    return np.arange(lens.sum()) + offs
