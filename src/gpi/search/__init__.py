"""Nearest-demo search: one interface (`SearchIndex`), one class per backend.

The hot path of every policy call: for each query, the K demos with the
smallest d(x | Γ_i), their nearest points and distances, under per-row
restrictions (`Restriction`). Backends:

* "numpy" (`NumpyIndex`): broadcasting over all states, then segment
  reductions; the reference, no extra dependency;
* "brute" (`BruteIndex`): the same in one compiled (numba) pass per query,
  the curve projection and the top-K included;
* "blocks" (`BlocksIndex`): exact branch and bound on bounding boxes of
  consecutive demo states, compiled; visits only the boxes that can hold
  one of the K best demos; the default with numba for Euclidean and angle
  metrics;
* "tree" (`TreeIndex`): exact, a k-d tree on a Euclidean embedding that
  bounds the metric from below, for large demo sets without numba;
* "ann" (`AnnIndex`): approximate (hnswlib HNSW) on the same embedding, for
  millions of states; its recall is measured by `gpi bench latency`.

The exact backends return the same demos, points and distances (tested);
"auto" picks "blocks" (or "brute" for metrics without box bounds) when
numba is installed, else "numpy". The compiled kernels are ordinary numba
functions (`gpi.search.kernels`) that take the metric as arrays
(`MetricProgram`): one compilation, cached on disk by numba, serves every
metric, weight and gain.
"""

from __future__ import annotations

import numpy as np

from gpi.demos import Demos
from gpi.metrics import StateMetric
from gpi.search.base import Restriction, SearchIndex, Segments
from gpi.search.blocks import BlockIndex, BlocksIndex
from gpi.search.embedding import AnnIndex, TreeIndex, lower_bound_embedding
from gpi.search.exhaustive import BruteIndex, NumpyIndex
from gpi.search.program import BACKENDS, MetricProgram, numba_available, resolve_backend

__all__ = [
    "BACKENDS",
    "INDEXES",
    "AnnIndex",
    "BlockIndex",
    "BlocksIndex",
    "BruteIndex",
    "MetricProgram",
    "NumpyIndex",
    "Restriction",
    "SearchIndex",
    "Segments",
    "TreeIndex",
    "lower_bound_embedding",
    "make_index",
    "numba_available",
    "resolve_backend",
]

INDEXES: dict[str, type[SearchIndex]] = {
    cls.name: cls for cls in (NumpyIndex, BruteIndex, BlocksIndex, TreeIndex, AnnIndex)
}


def make_index(
    backend: str,
    metric: StateMetric,
    demos: Demos,
    F: np.ndarray,
    projection: str,
    actuated: np.ndarray | None = None,
    gain: np.ndarray | None = None,
) -> SearchIndex:
    """The index of `backend` ("auto" resolved) over the demos, states F (n, N).

    `actuated` and `gain` let the compiled backends compose the flows beside the
    search (`SearchIndex.compose`)."""
    name = resolve_backend(backend, metric, F.dtype)
    cls = INDEXES[name]
    if name in ("brute", "blocks"):
        program = MetricProgram(metric)
        index = cls(metric, demos, F, projection, program)
        if actuated is not None and program.fusable:
            index.composition = program.compose_arrays(actuated, gain)
        return index
    return cls(metric, demos, F, projection)
