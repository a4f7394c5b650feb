"""ALOHA's tasks as declarations: `transfer_cube.toml` and `insertion.toml` (the state
parts, the joint-target action, the arms' kinematics on gym-aloha's MJCF model, the
presets' metric and GPI parameters), and the variants the task command runs from them
(`aloha_declaration`: another frame, the pixel policy's state, other GPI parameters).
The arms' chains are declared there once: `AlohaKinematics` and the controller's
adapter both build from them."""

from __future__ import annotations

import dataclasses

from gpi.control import GPIParams
from gpi.spec import FrameDecl, Part, TaskSpec, shipped_declaration
from gpi.tasks.aloha.env import check_task

__all__ = ["ALOHA_DECLARATIONS", "aloha_declaration"]

ALOHA_DECLARATIONS = {"transfer-cube": "transfer_cube.toml", "insertion": "insertion.toml"}
N_EMBED = 14  # the pixel policy's embedding (the action CNN's predicted action)


def _shipped(task: str) -> TaskSpec:
    check_task(task)
    return shipped_declaration("gpi.tasks.aloha", ALOHA_DECLARATIONS[task])


def aloha_declaration(task: str, obs: str = "state", frame: str = "object",
                      params: GPIParams | None = None) -> TaskSpec:  # fmt: skip
    """The task's declaration in `frame` ("object": the shipped one, each gripper in the
    frame of the object its arm approaches; "world": through the same kinematics in
    world coordinates; "joints": GPI on the joint targets, no kinematics), for the
    state observation or "pixels" ([qpos (14), the embedding (14)]: no object pose),
    with GPI's parameters `params` (None: the declaration's)."""
    spec = _shipped(task)
    changes: dict = {}
    if frame == "joints":
        changes["frame"] = FrameDecl(kind="world")
    elif frame != spec.frame.kind:
        changes["frame"] = dataclasses.replace(spec.frame, kind=frame)
    if obs == "pixels":
        if frame != "joints":
            raise ValueError(f"frame: {frame!r} needs the objects' poses, which the pixel "
                             "state does not hold; use 'joints'")  # fmt: skip
        robot = spec.state[:4]  # the arms and grippers
        embed = Part(name="embedding", key=robot[0].key, kind="vector",
                     index=tuple(range(14, 14 + N_EMBED)))  # fmt: skip
        changes.update(state=(*robot, embed), metric=())
    if params is not None:
        changes["gpi"] = params
    return dataclasses.replace(spec, **changes) if changes else spec

