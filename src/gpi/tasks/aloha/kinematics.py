"""ALOHA's arms through the env's own MuJoCo model, as a kinematics declaration.

`AlohaKinematics(task)` is `gpi.kinematics.MujocoChains` on gym-aloha's MJCF of the
task (the model the env steps), declared by `aloha_chains`: per arm its six joints
(`vx300s_<arm>/…`, qpos 0–5 and 7–12), its grasp point, the site `cali_<arm>_site1`
on its gripper link, 15 cm out between the fingertips (where the cube's centre sits
in a grasp: within 2 mm over the scripted demos), its gripper (qpos 6 and 13, the
fingers' joints from gym-aloha's normalisation) and the objects' bodies, whose
poses follow the joints in the policy's state [qpos (14), env_state (7 per object)].
The same declaration in TOML is `transfer_cube.toml`'s `[frame.kinematics]`.
"""

from __future__ import annotations

from gpi.kinematics import Chain, MujocoChains
from gpi.tasks.aloha.env import ALOHA_TASKS, check_task

__all__ = ["AlohaKinematics", "ARM_JOINTS", "GRIPPER_INDEX", "ARM_OBJECT", "aloha_chains"]

ARMS = ("left", "right")
# each arm's 6 joints and its gripper in the 14-d qpos
ARM_JOINTS = ((0, 1, 2, 3, 4, 5), (7, 8, 9, 10, 11, 12))
GRIPPER_INDEX = (6, 13)
# the object (index in env_state) each arm picks: transfer-cube, the cube for both (the
# right lifts it, the left takes it over); insertion, the socket (left) and the peg (right)
ARM_OBJECT = {"transfer-cube": (0, 0), "insertion": (1, 0)}
OBJECT_BODIES = {"transfer-cube": ("box",), "insertion": ("peg", "socket")}
JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")


def aloha_chains(task: str) -> dict:
    """The keyword arguments of `MujocoChains` for `task` (model path, chains, objects)."""
    from gym_aloha.constants import (
        ASSETS_DIR,
        PUPPET_GRIPPER_POSITION_CLOSE,
        PUPPET_GRIPPER_POSITION_OPEN,
    )

    check_task(task)
    close, open_ = PUPPET_GRIPPER_POSITION_CLOSE, PUPPET_GRIPPER_POSITION_OPEN
    chains = [
        Chain(joints=tuple(f"vx300s_{a}/{j}" for j in JOINTS), index=ARM_JOINTS[i],
              site=f"cali_{a}_site1", gripper=GRIPPER_INDEX[i],
              fingers=(f"vx300s_{a}/left_finger", f"vx300s_{a}/right_finger"),
              finger_closed=(close, -close), finger_open=(open_, -open_),
              finger_geoms=tuple(f"vx300s_{a}/10_{f}_gripper_finger"
                                 for f in ("left", "right")))  # fmt: skip
        for i, a in enumerate(ARMS)
    ]
    objects = [(b, 14 + 7 * j) for j, b in enumerate(OBJECT_BODIES[task])]
    xml = ASSETS_DIR / f"bimanual_viperx_{ALOHA_TASKS[task]}.xml"
    return {"mjcf": str(xml), "chains": chains, "objects": objects}


class AlohaKinematics(MujocoChains):
    """Forward kinematics, contacts and IK of one ALOHA task's model (see the module)."""

    def __init__(self, task: str, damping: float = 0.01, iterations: int = 3):
        self.task = task
        super().__init__(**aloha_chains(task), damping=damping, iterations=iterations)

