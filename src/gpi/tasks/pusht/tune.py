"""The PushT sweep: GPI's PushT options tried on the PushT `tune` seeds only.

The axes of the three passes (`gpi sweep pusht --passes 1 2 3`) and the
`SweepTask` that builds, changes and records a `PushTConfig`; the coordinate
descent itself is `gpi.eval.sweep.sweep`.
"""

from __future__ import annotations

from pathlib import Path

from gpi.eval.sweep import dataclass_sweep_task, sweep
from gpi.tasks.pusht.config import PushTConfig
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

__all__ = [
    "PUSHT_AXES",
    "PUSHT_AXES_PASS2",
    "PUSHT_AXES_DATA",
    "PUSHT_PASSES",
    "PUSHT_SWEEP",
    "sweep_pusht",
]

# (axis name, values); a value is a dict of PushTConfig fields (runtime fields flat).
PUSHT_AXES: list[tuple[str, list[dict]]] = [
    ("frame", [{"frame": "object"}, {"frame": "world"}]),
    ("projection", [{"projection": "curve"}, {"projection": "sample"}]),
    ("stop_at_end", [{"stop_at_end": True}, {"stop_at_end": False}]),
    ("k", [{"k": v} for v in (1, 2, 3, 5, 10)]),
    ("beta", [{"beta": v} for v in (0.3, 1.0, 3.0, 10.0)]),
    ("lambda2", [{"lambda2": v} for v in (0.0, 0.25, 0.5, 1.0)]),
    ("lambda1", [{"lambda1": v} for v in (0.5, 1.0, 1.5)]),
    ("horizon", [{"horizon": v} for v in (1, 2, 4, 8)]),
    ("w_angle", [{"w_angle": v} for v in (0.5, 1.0, 2.0)]),
    ("w_block", [{"w_block": v} for v in (0.5, 1.0, 2.0)]),
    ("w_agent", [{"w_agent": v} for v in (0.5, 1.0, 2.0)]),
    ("smoothing", [{"smoothing": v} for v in (1.0, 0.7, 0.4)]),
    (
        "noise",
        [
            {"noise_start": 0.0, "noise_end": 0.0},
            {"noise_start": 0.1, "noise_end": 0.001, "noise_steps": 100},
            {"noise_start": 0.02, "noise_end": 0.001, "noise_steps": 100},
        ],
    ),
    ("suppress_steps", [{"suppress_steps": v} for v in (0, 2, 5)]),
    ("subsample", [{"subsample": v} for v in (None, 0.5)]),
]


# A second coordinate pass from the first pass's choice: values beyond the first
# grid where it chose an edge (λ1, λ2), and soft composition (K > 1 with sharper β).
PUSHT_AXES_PASS2: list[tuple[str, list[dict]]] = [
    ("lambda2", [{"lambda2": v} for v in (1.0, 1.5, 1.9)]),
    ("lambda1", [{"lambda1": v} for v in (1.5, 2.0)]),
    (
        "k,beta",
        [{"k": 1}, {"k": 2, "beta": 3.0}, {"k": 2, "beta": 10.0}, {"k": 3, "beta": 10.0}],
    ),
    ("horizon", [{"horizon": v} for v in (1, 4)]),
    ("suppress_steps", [{"suppress_steps": v} for v in (2, 10)]),
]

# With generated demonstrations added (--extra-demos): denser data may want another
# composition, so K/β, λ2 and the suppression are tried again.
PUSHT_AXES_DATA: list[tuple[str, list[dict]]] = [
    (
        "k,beta",
        [{"k": 1}, {"k": 3, "beta": 10.0}, {"k": 3, "beta": 30.0}, {"k": 5, "beta": 10.0}],
    ),
    ("lambda2", [{"lambda2": v} for v in (1.0, 1.5, 1.9)]),
    ("suppress_steps", [{"suppress_steps": v} for v in (0, 2, 5)]),
]

PUSHT_PASSES = {1: PUSHT_AXES, 2: PUSHT_AXES_PASS2, 3: PUSHT_AXES_DATA}


PUSHT_SWEEP = dataclass_sweep_task(
    "pusht",
    "PushT",
    PushTConfig,
    {},
    max_steps=300,
    protocol_seeds=PUSHT_PROTOCOLS["tune"].seeds,
    forbidden=(0, 206),
)


def sweep_pusht(
    out: str | Path,
    start: PushTConfig | None = None,
    axes: list[tuple[str, list[dict]]] | None = None,
    seeds: tuple[int, int] | None = None,
    workers: int | None = None,
    max_steps: int = 300,
    resume: bool = False,
    log=print,
    spec_extra: dict | None = None,
) -> dict:
    """`sweep` of PushT (axes default `PUSHT_AXES`)."""
    return sweep(PUSHT_SWEEP, out, start, axes or PUSHT_AXES, seeds, workers, max_steps,
                 resume, log, spec_extra)  # fmt: skip
