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
depth first, nearer child first, and skips every node whose bound exceeds
τ, the K-th best per-demo distance so far. Every state or segment point left
out is then farther than the K-th best demo, so the K best demos, their
nearest states and every segment the curve projection must solve are
exactly those of the exhaustive search (same code for the distances, so the
same bits; tested against "numpy" and "brute"). The curve projection then
solves those segments nearest bound first and stops at the first bound past
the K-th best distance on the curves.

Cost grows with the number of boxes near the query, not with N.
"""

from __future__ import annotations

import numpy as np

from gpi.search import (
    _ANGLE,
    _EUCLID,
    MetricProgram,
    _distance_lines,
    _wrap_lines,
    segment_solver_source,
)

__all__ = ["BlockIndex", "block_search_kernel", "block_rows_kernel", "block_act_kernel"]

# A bound is trusted to this relative precision (rounding in the boxes' unwrapped
# angles and in the distance sums): a block is skipped only if bound·(1 − slack) > τ.
_SLACK = 1e-9
# coordinates tried per tree split (all of them up to this many)
_SPLIT_CANDIDATES = 8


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
        block: int = 10,
    ):
        if not program.fusable:
            raise ValueError(
                "backend 'blocks': needs a metric of Euclidean and angle terms "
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
    periods = {}
    for t, kind in enumerate(program.kinds):
        if kind == _ANGLE:
            for c in range(program.ptr[t], program.ptr[t + 1]):
                periods[int(program.idx[c])] = float(program.periods[t])
    lo = np.empty((n, bstart.size))
    hi = np.empty((n, bstart.size))
    for f in range(n):
        row = F[f].astype(np.float64)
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


def _build_tree(lo, hi, weights):
    """Binary tree over blocks: boxes (n_nodes, 2n) float32 rounded outward, children."""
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
        if candidates.size > _SPLIT_CANDIDATES:
            # high-dimensional states: try only the coordinates along which the
            # centres spread most (the split is a heuristic; search stays exact)
            spread = weights[candidates] * (c[candidates].max(axis=1) - c[candidates].min(axis=1))
            candidates = candidates[np.argsort(-spread, kind="stable")[:_SPLIT_CANDIDATES]]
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
    box = np.array(boxes)
    box32 = box.astype(np.float32)
    # float32 boxes that still hold every point: lo rounded down, hi up
    low, high = box32[:, :n], box32[:, n:]
    low = np.where(low > box[:, :n], np.nextafter(low, np.float32(-np.inf)), low)
    high = np.where(high < box[:, n:], np.nextafter(high, np.float32(np.inf)), high)
    return np.ascontiguousarray(np.concatenate([low, high], axis=1)), np.array(child, np.int32)


def _norm(weight: float, squares: list[str]) -> str:
    """w·sqrt(Σ g²) as source; one coordinate needs no root (the gaps are ≥ 0)."""
    if len(squares) == 1:
        return f"{weight!r} * {squares[0].split(' * ')[0]}"
    return f"{weight!r} * np.sqrt({' + '.join(squares)})"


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


_cache: dict = {}


def block_search_kernel(program: MetricProgram):
    """The branch-and-bound search for this metric, generated and compiled (numba).

    kernel(X (B, n), F (n, N), *BlockIndex.arrays, starts, ends, state_mask
    (B, N) or (0, 0), demo_mask (B, E) or (0, 0), exclude (B, L) state
    indices (−1: none) or (0, 0), K, curve, out_demo, out_flat, out_dist
    (B, K)) → per-row number of demos found (< K only when fewer are allowed).
    """
    key = ("blocks", program.key)
    if key in _cache:
        return _cache[key]
    import numba

    scope = {"np": np}
    exec(compile(_kernel_source(program), "<gpi blocks kernel>", "exec"), scope)
    for name in ("dist", "seglen", "segdist", "solve", "bound", "segbound", "push", "bdemo_of"):
        scope[name] = numba.njit(inline="always")(scope[name])
    fn = numba.njit(nogil=True)(scope["search"])
    _cache[key] = fn
    return fn


def block_rows_kernel(search):
    """The search with its outputs made inside the compiled call: kernel(X, F,
    *BlockIndex.arrays, starts, ends, block, smask, dmask, excl, K, curve) →
    (demo, flat, dist (B, K), found (B,))."""
    key = ("rows", search)
    if key in _cache:
        return _cache[key]
    import numba

    @numba.njit(nogil=True)
    def rows(X, F, bstart, bdemo, NB, child, starts, ends, block, smask, dmask, excl, K,
             curve):  # fmt: skip
        B = X.shape[0]
        demo = np.empty((B, K), np.int64)
        flat = np.empty((B, K))
        dist = np.empty((B, K))
        found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, smask, dmask,
                       excl, K, curve, demo, flat, dist)  # fmt: skip
        return demo, flat, dist, found

    _cache[key] = rows
    return rows


def block_act_kernel(search, compose):
    """`act` in one compiled call: the blocks search then the composition, for
    unrestricted queries. kernel(X, F, *BlockIndex.arrays, starts, ends, block,
    K, curve, A, stop_at_end, unit, beta, l1, l2) → (action (B, m), status):
    0 done, 1 some row found fewer than K demos (the caller then goes the
    general way), 2 X holds NaN or inf."""
    key = ("act", search, compose)
    if key in _cache:
        return _cache[key]
    import numba

    @numba.njit(nogil=True)
    def act(X, F, bstart, bdemo, NB, child, starts, ends, block, K, curve, A, stop_at_end,
            unit, beta, l1, l2):  # fmt: skip
        B, n = X.shape
        m = A.shape[1]
        action = np.empty((B, m))
        for b in range(B):
            for c in range(n):
                if not np.isfinite(X[b, c]):
                    return action, 2
        demo = np.empty((B, K), np.int64)
        flat = np.empty((B, K))
        dist = np.empty((B, K))
        none = np.zeros((0, 0), np.bool_)
        found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, none, none,
                       np.zeros((0, 0), np.int64), K, curve, demo, flat, dist)  # fmt: skip
        for b in range(B):
            if found[b] < K:
                return action, 1
        compose(X, demo, flat, dist, F, A, ends, stop_at_end, unit, beta, l1, l2,
                np.empty((B, K)), np.empty((B, K, n)), np.empty((B, K, m)),
                np.empty((B, K, m)), action)  # fmt: skip
        return action, 0

    _cache[key] = act
    return act


def _kernel_source(program: MetricProgram) -> str:
    """Python source of the kernel: the metric's distance, segment and box-bound
    code written out term by term (as `gpi.search` does for "brute")."""
    ind = "    "

    def state_coord(c, f, kind, per):
        if kind == _EUCLID:
            return [f"{ind}e{c} = x[{f}] - np.float64(F[{f}, j])"]
        return _wrap_lines(f"e{c}", f"x[{f}] - np.float64(F[{f}, j])", per, ind)

    def pair_coord(c, f, kind, per):
        if kind == _EUCLID:
            return [f"{ind}e{c} = np.float64(F[{f}, j]) - np.float64(F[{f}, j + 1])"]
        return _wrap_lines(f"e{c}", f"np.float64(F[{f}, j]) - np.float64(F[{f}, j + 1])", per, ind)

    src = []
    for name, args, coord in (
        ("dist", "x, F, j", state_coord),
        ("seglen", "F, j", pair_coord),
    ):
        lines, total = _distance_lines(program, coord, ind)
        src += [f"def {name}({args}):", *lines, f"{ind}return {total}", ""]

    # the box bound: per coordinate the gap to [lo, hi] (on a circle, to the arc),
    # for a tree node's box and for one segment's (its two ends, angles unwrapped)
    def node_box(c, f, kind, per):
        return [f"{ind}lo = np.float64(NB[i, {f}])", f"{ind}hi = np.float64(NB[i, h + {f}])"]

    def segment_box(c, f, kind, per):
        lines = [f"{ind}a = np.float64(F[{f}, j])", f"{ind}z = np.float64(F[{f}, j + 1])"]
        if kind == _EUCLID:
            return lines + [f"{ind}lo = min(a, z)", f"{ind}hi = max(a, z)"]
        lines += _wrap_lines("w", "a - z", per, ind)
        return lines + [f"{ind}lo = min(a, a - w)", f"{ind}hi = max(a, a - w)"]

    for head, box in (
        (["def bound(x, NB, i):", f"{ind}h = NB.shape[1] // 2"], node_box),
        (["def segbound(x, F, j):"], segment_box),
    ):
        src += head
        total = []
        for t, kind in enumerate(program.kinds):
            parts = []
            per = float(program.periods[t])
            for c in range(program.ptr[t], program.ptr[t + 1]):
                f = int(program.idx[c])
                src += box(c, f, kind, per)
                if kind == _EUCLID:  # branch-free: one of the two gaps is 0
                    src.append(f"{ind}g{c} = max(lo - x[{f}], 0.0) + max(x[{f}] - hi, 0.0)")
                else:
                    # r ∈ [0, P): where x sits past lo on the circle; the arc is
                    # [0, hi − lo] (all of it when hi − lo ≥ P, then the gap is ≤ 0;
                    # rounding that leaves r just outside [0, P) also gives ≤ 0)
                    src += [
                        f"{ind}r = x[{f}] - lo",
                        f"{ind}r = r - {per!r} * np.floor(r * {1.0 / per!r})",
                        f"{ind}g{c} = max(min(r - (hi - lo), {per!r} - r), 0.0)",
                    ]
                parts.append(f"g{c} * g{c}")
            total.append(_norm(program.weights[t], parts))
        src += [f"{ind}return {' + '.join(total)}", ""]
    src.append(segment_solver_source(program))
    src.append(_SEARCH_TEMPLATE.replace("SLACK", repr(1.0 - _SLACK)))
    return "\n".join(src)


_SEARCH_TEMPLATE = """
def bdemo_of(j, starts):
    # the demo holding flat state j (binary search in the demo starts)
    lo = 0
    hi = starts.size - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if starts[mid] <= j:
            lo = mid
        else:
            hi = mid - 1
    return lo


def push(topd, tope, ntop, K, e, d):
    # keep the K best (distance, demo) pairs sorted; demo e's distance became d
    pos = -1
    for r in range(ntop):
        if tope[r] == e:
            pos = r
    if pos < 0:
        if ntop < K:
            pos = ntop
            ntop += 1
        elif d < topd[K - 1] or (d == topd[K - 1] and e < tope[K - 1]):
            pos = K - 1
        else:
            return ntop
    topd[pos] = d
    tope[pos] = e
    while pos > 0 and (
        topd[pos] < topd[pos - 1] or (topd[pos] == topd[pos - 1] and tope[pos] < tope[pos - 1])
    ):
        topd[pos], topd[pos - 1] = topd[pos - 1], topd[pos]
        tope[pos], tope[pos - 1] = tope[pos - 1], tope[pos]
        pos -= 1
    return ntop


def search(X, F, bstart, bdemo, NB, child, starts, ends, block,
           smask, dmask, excl, K, curve, out_demo, out_flat, out_dist):
    B = X.shape[0]
    E = starts.size
    n_nodes = child.size
    use_s = smask.shape[0] > 0
    use_d = dmask.shape[0] > 0
    n_ex = excl.shape[1] if excl.shape[0] > 0 else 0
    vd = np.full(E, np.inf)
    vj = np.full(E, -1, np.int64)
    cd = np.empty(E)
    ci = np.empty(E)
    touched = np.empty(E, np.int64)
    stack_d = np.empty(n_nodes)
    stack_i = np.empty(n_nodes, np.int64)
    seen_i = np.empty(n_nodes, np.int64)
    seen_d = np.empty(n_nodes)
    topd = np.empty(K)
    tope = np.empty(K, np.int64)
    found = np.empty(B, np.int64)
    cand_j = np.empty(64, np.int64)
    cand_b = np.empty(64)
    for b in range(B):
        x = X[b]
        nt = 0
        ntop = 0
        n_seen = 0
        tau = np.inf
        # 1. per-demo nearest states: depth first down the tree, the nearer child
        # first, skipping every node whose bound exceeds τ
        stack_d[0] = bound(x, NB, 0)
        stack_i[0] = 0
        hs = 1
        while hs > 0:
            hs -= 1
            lb = stack_d[hs]
            node = stack_i[hs]
            if lb * SLACK > tau:
                continue
            while child[node] >= 0:  # descend, leaving the farther child for later
                c0 = child[node]
                l0 = bound(x, NB, c0)
                l1 = bound(x, NB, c0 + 1)
                if l1 < l0:
                    c0, l0, l1 = c0 + 1, l1, l0
                    c1 = c0 - 1
                else:
                    c1 = c0 + 1
                if l1 * SLACK <= tau:
                    stack_d[hs] = l1
                    stack_i[hs] = c1
                    hs += 1
                if l0 * SLACK > tau:
                    node = -1
                    break
                node = c0
                lb = l0
            if node < 0:
                continue
            i = -1 - child[node]
            e = bdemo[i]
            if use_d and not dmask[b, e]:
                continue
            bs = bstart[i]
            be = min(bs + block, ends[e])
            seen_i[n_seen] = i
            seen_d[n_seen] = lb
            n_seen += 1
            ex = False
            for r in range(n_ex):
                if excl[b, r] >= bs and excl[b, r] < be:
                    ex = True
            for j in range(bs, be):
                if use_s and not smask[b, j]:
                    continue
                if ex:
                    skip = False
                    for r in range(n_ex):
                        if excl[b, r] == j:
                            skip = True
                    if skip:
                        continue
                d = dist(x, F, j)
                if d < vd[e] or (d == vd[e] and j < vj[e]):
                    if vj[e] < 0:
                        touched[nt] = e
                        nt += 1
                    vd[e] = d
                    vj[e] = j
                    ntop = push(topd, tope, ntop, K, e, d)
                    if ntop == K:
                        tau = topd[K - 1]
        found[b] = ntop
        for r in range(nt):
            e = touched[r]
            cd[e] = vd[e]
            ci[e] = vj[e]
        # 2. the curve projection: segments whose bound can beat their demo's
        # nearest state and the K-th best (as the exhaustive refinement), in the
        # blocks visited (every block whose bound is below τ was); then solved
        # nearest bound first, until the bound exceeds the K-th best distance on
        # the curves so far (no later segment can enter the K best or move them)
        if curve:
            nc = 0
            for r0 in range(n_seen):
                if seen_d[r0] * SLACK > tau:
                    continue
                i = seen_i[r0]
                e = bdemo[i]
                for j in range(bstart[i], min(bstart[i] + block, ends[e] - 1)):
                    ok = True
                    if use_s and not (smask[b, j] and smask[b, j + 1]):
                        ok = False
                    for r in range(n_ex):
                        if excl[b, r] == j or excl[b, r] == j + 1:
                            ok = False
                    if not ok:
                        continue
                    bnd = 0.5 * (dist(x, F, j) + dist(x, F, j + 1) - seglen(F, j))
                    if not (bnd < vd[e] and bnd <= tau):
                        continue
                    box = segbound(x, F, j)  # the segment's own box: tighter when long
                    if not (box * SLACK < vd[e] and box * SLACK <= tau):
                        continue
                    if nc == cand_j.size:
                        cand_j = np.concatenate((cand_j, np.empty(nc, np.int64)))
                        cand_b = np.concatenate((cand_b, np.empty(nc)))
                    # insertion by bound (a handful of candidates)
                    key = max(bnd, box) * SLACK
                    pos = nc
                    while pos > 0 and cand_b[pos - 1] > key:
                        cand_b[pos] = cand_b[pos - 1]
                        cand_j[pos] = cand_j[pos - 1]
                        pos -= 1
                    cand_b[pos] = key
                    cand_j[pos] = j
                    nc += 1
            nk = ntop  # topd/tope hold the K best per-demo nearest states
            for r in range(nc):
                if nk == K and cand_b[r] > topd[K - 1]:
                    break
                j = cand_j[r]
                e = bdemo_of(j, starts)
                best, best_s = solve(x, F, j)
                # strictly better, or an equal segment earlier in the demo
                # (the exhaustive pass visits segments in order)
                if best < cd[e] or (best == cd[e] and cd[e] < vd[e] and j + best_s < ci[e]):
                    if best < cd[e]:
                        nk = push(topd, tope, nk, K, e, best)
                    cd[e] = best
                    ci[e] = j + best_s
        # 3. the K best demos (ties to the lower demo index)
        ntop = 0
        for r in range(nt):
            e = touched[r]
            ntop = push(topd, tope, ntop, K, e, cd[e])
        for k in range(K):
            if k < ntop:
                e = tope[k]
                out_demo[b, k] = e
                out_flat[b, k] = ci[e]
                out_dist[b, k] = cd[e]
            else:
                out_demo[b, k] = -1
        for r in range(nt):
            e = touched[r]
            vd[e] = np.inf
            vj[e] = -1
    return found
"""
