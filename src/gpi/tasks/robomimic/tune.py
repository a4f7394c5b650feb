"""The robomimic sweep: GPI's arm options tried on the robomimic `tune` seeds only.

Axes, in order: the attraction's frame, K and β, λ2, the suppression, the rotation
weight in the metric, the gripper command (blended or its sign), the stationary
runs' leaving command (`stationary_tol`), the object-to-eef quaternion (chord,
geodesic or left out), the rotation's attraction gain (`lambda2_rotation`), the stall
escape (`stall_steps`). Every run is kept
(docs/sweeps/robomimic_<task>_tune.md).
"""

from __future__ import annotations

from gpi.eval.protocols import GENERATION_SEEDS
from gpi.eval.sweep import SweepTask, dataclass_sweep_task
from gpi.tasks.robomimic.env import HORIZON
from gpi.tasks.robomimic.policy import ATTRACTION_FRAMES, ArmConfig
from gpi.tasks.robomimic.protocols import ROBOMIMIC_PROTOCOLS

__all__ = ["ROBOMIMIC_AXES", "robomimic_sweep_task"]

ROBOMIMIC_AXES: list[tuple[str, list[dict]]] = [
    ("attraction_frame", [{"attraction_frame": v} for v in ATTRACTION_FRAMES]),
    ("k,beta", [{"k": 3, "beta": 1.0}, {"k": 1}, {"k": 5, "beta": 1.0}, {"k": 3, "beta": 3.0}]),
    ("lambda2", [{"lambda2": v} for v in (0.1, 0.0, 0.3)]),
    ("suppress_steps", [{"suppress_steps": v} for v in (0, 3)]),
    ("rot_weight", [{"rot_weight": v} for v in (0.05, 0.2)]),
    ("gripper", [{"gripper": v} for v in ("blend", "binary")]),
    ("stationary_tol", [{"stationary_tol": v} for v in (0.0, 0.5, 1.0)]),
    ("relative_quat", [{"relative_quat": v} for v in ("chord", "geodesic", "off")]),
    ("lambda2_rotation", [{"lambda2_rotation": v} for v in (None, 0.3, 0.5, 1.0)]),
    ("stall_steps", [{"stall_steps": v} for v in (0, 5, 10)]),
]


def robomimic_sweep_task(task: str, demos: str | None, n_demos: int | None = None) -> SweepTask:
    """The `SweepTask` of GPI on robomimic `task` with these demos (the default set if None)."""
    reserved = GENERATION_SEEDS["robomimic"]
    return dataclass_sweep_task(
        "robomimic", f"robomimic {task}", ArmConfig,
        {"task": task, "policy": "gpi", "demos": demos, "n_demos": n_demos},
        max_steps=HORIZON, protocol_seeds=ROBOMIMIC_PROTOCOLS["tune"].seeds,
        forbidden=(reserved.start, reserved.stop),
        criterion="pc_success (no reward here; a tie keeps the incumbent)",
    )  # fmt: skip
