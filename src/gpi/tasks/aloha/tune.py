"""The ALOHA sweep: GPI's options on the 14 joints, tried on the ALOHA `tune` seeds only.

Axes, in order: the horizon H (1, 10, 100: the paper runs 100), K, λ2, the
object-position weight in the metric, then K with a softer β (at β = 1 the
softmax over the K nearest is all but one-hot: K > 1 only blends at lower β). Those
ran in the joint frame, before the object frame existed (docs/sweeps/
aloha_<task>_tune.md; `AlohaConfig()`'s frame is still "joints").
`FRAME_AXIS` then compared the frames at that preset (`gpi sweep aloha --from-preset
--axes frame`, docs/sweeps/aloha_<task>_frame_tune.md). Every run is kept.
"""

from __future__ import annotations

from gpi.eval.protocols import GENERATION_SEEDS
from gpi.eval.sweep import SweepTask, dataclass_sweep_task
from gpi.tasks.aloha.env import HORIZON
from gpi.tasks.aloha.policy import AlohaConfig
from gpi.tasks.aloha.protocols import ALOHA_PROTOCOLS

__all__ = ["ALOHA_AXES", "FRAME_AXIS", "aloha_sweep_task"]

ALOHA_AXES: list[tuple[str, list[dict]]] = [
    ("horizon", [{"horizon": v} for v in (1, 10, 100)]),
    ("k", [{"k": v} for v in (1, 3)]),
    ("lambda2", [{"lambda2": v} for v in (1.0, 0.5)]),
    ("object_weight", [{"object_weight": v} for v in (10.0, 3.0, 30.0)]),
    ("k_beta", [{"k": 2, "beta": 0.1}, {"k": 3, "beta": 0.1}, {"k": 3, "beta": 0.03}]),
]
FRAME_AXIS = ("frame", [{"frame": "object"}, {"frame": "joints"}])


def aloha_sweep_task(task: str, demos: str, n_demos: int | None = None) -> SweepTask:
    """The `SweepTask` of GPI on ALOHA `task` with the demos in folder `demos`."""
    reserved = GENERATION_SEEDS["aloha"]
    return dataclass_sweep_task(
        "aloha", f"aloha {task} (state)", AlohaConfig,
        {"task": task, "obs": "state", "policy": "gpi", "demos": demos, "n_demos": n_demos},
        max_steps=HORIZON, protocol_seeds=ALOHA_PROTOCOLS["tune"].seeds,
        forbidden=(reserved.start, reserved.stop),
    )  # fmt: skip
