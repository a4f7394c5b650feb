"""ALOHA's arms through the env's own MuJoCo model.

`AlohaKinematics(task)` is `gpi.kinematics.MujocoChains` on gym-aloha's MJCF of the
task (the model the env steps), with the chains the task's declaration names
(`transfer_cube.toml`, `insertion.toml`: `[frame.kinematics]`): per arm its six joints
(`vx300s_<arm>/…`, qpos 0–5 and 7–12), its grasp point, the site `cali_<arm>_site1`
on its gripper link, 15 cm out between the fingertips (where the cube's centre sits
in a grasp: within 2 mm over the scripted demos), its gripper (qpos 6 and 13, the
fingers' joints from gym-aloha's normalisation) and the objects' bodies, whose
poses follow the joints in the policy's state [qpos (14), env_state (7 per object)].
"""

from __future__ import annotations

from gpi.declared import Layout, mujoco_chain_arguments
from gpi.kinematics import MujocoChains
from gpi.tasks.aloha.declaration import aloha_declaration

__all__ = ["AlohaKinematics", "GRIPPER_INDEX"]

GRIPPER_INDEX = (6, 13)  # each arm's gripper in the 14-d qpos


class AlohaKinematics(MujocoChains):
    """Forward kinematics, contacts and IK of one ALOHA task's model: the chains its
    declaration's `[frame.kinematics]` names (see the module)."""

    def __init__(self, task: str, damping: float = 0.01, iterations: int = 3):
        self.task = task
        spec = aloha_declaration(task)
        args = mujoco_chain_arguments(spec, Layout.indexed(spec))
        super().__init__(**{**args, "damping": damping, "iterations": iterations})
