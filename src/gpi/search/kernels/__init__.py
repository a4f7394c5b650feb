"""The compiled kernels: ordinary numba functions of the metric given as arrays.

A metric reaches the kernels as `MetricProgram.arrays` (P): term t has kind
`PI[TKIND, t]` (Euclidean, angle, quaternion, cosine), weight, period (angles)
and coordinates `idx[PI[TPTR, t]:PI[TPTR, t + 1]]`; the same facts per coordinate slot
let metrics of Euclidean and angle terms (most of them) run as one flat loop
over their coordinates, which has fewer branches and dependent loads than a
loop over terms. Every function loops over the metric's arrays, so one
compilation serves every metric, weight vector and gain (numba caches the
machine code on disk, `cache=True`, beside this module or in
`NUMBA_CACHE_DIR`); nothing is generated or imported at run time.

Sums run in the order numpy's reference adds a handful of terms (the first
term, then the others one by one), so the compiled backends return the same
bits as the numpy reference.

Inlining. The helpers of the inner loops (a distance or a bound per state or
segment: `dist`, `between`, `bound`, their term loops, `wrap`) are inlined by
numba at each call site (`inline="always"`), which the leaf loop's speed needs.
The helpers called a few times per query (the search's phases, the curve solver's
golden section and its table, the heap, the flows of a slot, segment distances)
are ordinary calls: numba types an inlined helper again at every site, so inlining
them cost compile time (the default set: 54.7 s against 34.4 s for `gpi warmup`,
one run each on an empty cache) and no measurable time per query (the same
answers: LLVM keeps IEEE arithmetic either way). For the same reason an inlined
helper has one call site per function where a loop allows it (the two children's
bounds in one loop), a site off the leaf loops calls `dist_call` rather than
inlining `dist`, the term loop of `bound_terms` reaches the gap from one site (a
term of one coordinate too), and counters passed to a helper are typed
(`np.int64(0)`: a literal argument compiles the helper once more): 30.3 s against
40.4 s, then 26–27 s against 31–32 s for the fit and first act (the gap's site).

What is where, one module per concern: `distance` (from a query to a state,
`dist`; between consecutive states, `seglen`; to a point on a segment,
`segdist`); `curve` (the curve projection's solver, `solve`); `exhaustive` (the
"brute" search: `nearest`, `rows`); `bounds` (the box bounds `bound`,
`segbound`); `blocks` (the branch and bound: `search`, `block_rows`); `compose`
(the composition of the flows, `compose`, and the search and composition in one
call, `query`, and its action alone, `act`).

The solver. Along a segment, d(x, p(s)) is convex in s for sums of weighted
norms of affine functions, which is what Euclidean terms are. An angle
coordinate's wrapped difference is affine in s except where the query's
antipode passes (the difference jumps from +P/2 to −P/2, a local maximum of
the distance); a quaternion term 2·arccos|⟨q, slerp(s)⟩| is convex in s
except where ⟨q, slerp(s)⟩ = 0 (a maximum, π). So the segment is cut at
those points and golden-section search runs on each piece, where the sum is
convex: the minimum found is the exact one (to the bracket, 4e-9 of the
piece). A cosine term is unimodal alone (one critical point of ⟨x, p(s)⟩/|p(s)|,
in closed form, is cut at), but not convex: beside other terms each piece is
also cut in 8, and the answer is the best local minimum found (not a proof).
The curve phase filters a visited block's segments by (D_j + D_j+1 − L)/2 with
L the block's longest segment, then with the segment's own length. The branch
and bound gives each solve a limit (no answer above it can change
the K best); on a convex piece the search stops as soon as the chords through
its measured points prove the piece's minimum lies above the limit.

The query of row b is read as `XT[:, b]` (XT = X.T, feature-major as the demo
states F (n, N)), so one distance function serves a query and a demo state.
"""

from __future__ import annotations

import os
import sys

from gpi.io import atomic_write_bytes
from gpi.search.kernels.blocks import block_lengths, block_rows, search
from gpi.search.kernels.compose import act, compose, query
from gpi.search.kernels.curve import _PREP, solve
from gpi.search.kernels.exhaustive import nearest, rows

__all__ = ["nearest", "rows", "search", "block_rows", "block_lengths", "compose", "act", "query",
           "solve",
           "announce_compilation", "cache_folder", "source_files", "_PREP"]  # fmt: skip


def source_files() -> list[str]:
    """The kernels' source files (what numba's cache is stamped with)."""
    here = os.path.dirname(__file__)
    return sorted(os.path.join(here, f) for f in os.listdir(here) if f.endswith(".py"))


def _sources_stamp() -> str:
    """Every kernel source's modification time and size (numba's own test, per file)."""
    stats = [os.stat(f) for f in source_files()]
    return " ".join(f"{st.st_mtime_ns}:{st.st_size}" for st in stats)


def cache_folder() -> str | None:
    """numba's cache folder for these kernels (a private attribute: best effort; None
    where it is not found)."""
    try:
        return search._cache._cache_path
    except AttributeError:
        return None


def _drop_stale_cache() -> None:
    """numba checks a cached kernel against its own file only, but the kernels inline
    functions of the other modules here: when any of these files changed since the
    cache was written, its entries are removed (numba compiles them afresh), and so are
    `gpi warmup`'s marks of compiled kernel sets (`gpi.search.warmup`)."""
    folder = cache_folder()
    if folder is None:
        return
    stamp_file = os.path.join(folder, "gpi-kernel-sources.stamp")
    stamp = _sources_stamp()
    try:
        with open(stamp_file) as f:
            if f.read() == stamp:
                return
    except OSError:
        pass
    modules = tuple(os.path.basename(f)[:-3] + "." for f in source_files())
    try:
        names = os.listdir(folder)
    except OSError:
        names = []
    for name in names:
        compiled = name.startswith(modules) and name.endswith((".nbi", ".nbc"))
        if compiled or (name.startswith("gpi-") and name.endswith(".compiled")):
            try:
                os.unlink(os.path.join(folder, name))
            except OSError:
                pass
    try:
        os.makedirs(folder, exist_ok=True)
        atomic_write_bytes(stamp_file, lambda f: f.write(stamp.encode()))
    except OSError:  # a read-only cache: numba then keeps its own per-file checks
        pass


_drop_stale_cache()
_announced = False


def announce_compilation() -> None:
    """One line on stderr when numba has no cached machine code for these kernels yet
    (the first use on a machine compiles them once, for every metric)."""
    global _announced
    if _announced or os.environ.get("GPI_QUIET"):
        return
    _announced = True
    folder = cache_folder()
    try:  # numba's cache index of the largest kernel (a private attribute: best effort)
        index = search._cache._cache_file._index_path
    except AttributeError:
        return
    if not os.path.exists(index):
        print("gpi: compiling the search kernels (once per machine, for every metric; "
              f"cached by numba in {folder})", file=sys.stderr)  # fmt: skip
