"""A task declaration (`TaskSpec`): what the task adapters know, as data a user writes.

A declaration says, for one robot and dataset:

* the **state**, as named parts read from the dataset's keys (or index ranges of
  them): the robot part (a position, or joints), each object's pose (x, y, θ on the
  plane; position + quaternion in 3-D, wxyz or xyzw), a gripper coordinate, other
  context. A part may come from a named transform of its key's values
  (`TRANSFORMS`: LeRobot's PushT gives the block as 8 keypoints, and
  "pose2d_from_keypoints" is the rigid fit to a pose);
* the **action**: what it is ("target": where the driven parts should go, joint
  targets included; "delta": how far they move), which parts it drives, its bounds;
* the **frame**: "world", or "object" (the robot part in the frame of the object it
  approaches, the actions mapped back: appendix C.1);
* the **metric**'s terms (a part or a part's position / angle / rotation, a metric
  kind, a weight and a scale), GPI's parameters (`GPIParams`, with the runtime
  options: horizon, suppression, noise, smoothing, subsampling) and stop_at_end;
* the **env** (a Gymnasium id, its keyword arguments, which observation key holds
  each dataset key, the step limit, whose protocols apply) and how an episode
  **succeeds** (an info key, a reward threshold, or `terminated`).

It is read from and written to TOML (`TaskSpec.from_toml`, `to_toml`); every field
has a default and is checked with a message naming the field and what was given.
`gpi fit --data D --spec S.toml` fits GPI on it and writes a policy file that
carries it; `gpi.load(F)` returns the GPI controller it declares (`gpi.declared`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from gpi.control import GPI_NAMES, GPIParams
from gpi.io import write_text
from gpi.runtime import RuntimeOptions

__all__ = [
    "ACTION_KINDS",
    "FRAME_KINDS",
    "PART_KINDS",
    "SUCCESS_KINDS",
    "TRANSFORMS",
    "ActionDecl",
    "EnvDecl",
    "ChainDecl",
    "FrameDecl",
    "KinematicsDecl",
    "Part",
    "SpecError",
    "SuccessDecl",
    "TrackingDecl",
    "TaskSpec",
    "TermDecl",
    "dumps_toml",
    "loads_toml",
    "shipped_declaration",
]


class SpecError(ValueError):
    """A declaration field that cannot be used: the message names the field and the value."""


# the kinds of state part, and how many coordinates each has (None: any number)
PART_KINDS = {"position": None, "pose2d": 3, "pose3d": 7, "joints": None, "gripper": None,
              "vector": None}  # fmt: skip
ROLES = ("robot", "object", "gripper", "context")
_DEFAULT_ROLE = {"position": "robot", "joints": "robot", "pose2d": "object", "pose3d": "object",
                 "gripper": "gripper", "vector": "context"}  # fmt: skip
# named transforms: a key's values → a part's coordinates (gpi.declared implements them)
TRANSFORMS = {"pose2d_from_keypoints": "pose2d"}
ACTION_KINDS = ("target", "delta", "force")
FRAME_KINDS = ("world", "object")
SUCCESS_KINDS = ("info", "reward", "terminated")
METRIC_KINDS = ("euclidean", "angle", "axial_angle", "quaternion", "cosine")
# which coordinates of a part a metric term compares
TERM_COORDS = ("all", "position", "angle", "rotation")
NONE = "-"  # an action coordinate that drives no state part


def _fail(name: str, problem: str, value: Any) -> SpecError:
    return SpecError(f"{name}: {problem}, got {value!r}")


def _str(name: str, v: Any, allowed=None, empty: bool = False) -> str:
    if not isinstance(v, str) or (not v and not empty):
        raise _fail(name, "expected a non-empty string", v)
    if allowed is not None and v not in allowed:
        raise _fail(name, f"expected one of {tuple(allowed)}", v)
    return v


def _number(name: str, v: Any, positive: bool = False) -> float:
    if isinstance(v, str) and v.strip().lower() in ("pi", "π"):
        v = math.pi  # a scale of π radians, written as TOML allows
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(name, "expected a finite number", v)
    if positive and not v > 0:
        raise _fail(name, "expected a number > 0", v)
    return float(v)


def _ints(name: str, v: Any) -> tuple[int, ...] | None:
    if v is None:
        return None
    if isinstance(v, str) and "-" in v[1:]:  # "2-4": a range, end included
        a, b = v.split("-", 1)
        try:
            v = list(range(int(a), int(b) + 1))
        except ValueError:
            raise _fail(name, "expected a list of indices or a range 'A-B'", v) from None
    if (
        not isinstance(v, (list, tuple))
        or not v
        or any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in v)
    ):
        raise _fail(name, "expected a non-empty list of indices >= 0 (or a range 'A-B')", v)
    if len(set(v)) != len(v):
        raise _fail(name, "repeated indices", v)
    return tuple(int(i) for i in v)


def _unknown(name: str, d: dict, cls) -> None:
    known = {f.name for f in fields(cls)}
    extra = sorted(set(d) - known)
    if extra:
        raise SpecError(f"{name}: unknown field(s) {extra}; known: {sorted(known)}")


def _table(name: str, d: Any) -> dict:
    if not isinstance(d, dict):
        raise _fail(name, "expected a table", d)
    return d


@dataclass(frozen=True)
class Part:
    """One named part of the state: `index` coordinates of dataset key `key` (None: all
    of it), or a `transform` of them (`reference`: the keypoints' own shape, a list of
    points or a named shape such as "pusht-tee"; default the first data row's).

    The env side: `obs_key` is the observation's key holding this part (default: the
    env's `obs_keys` mapping of `key`, else `key`); `obs_index` / `obs_transform` how
    it is read there (default: `index` / `transform` when the observation holds the
    dataset's key, else all of it as it is).

    `policy` false: the part is read from each observation for the action's own use
    (a force action's velocity feedback, `TrackingDecl`) and is not in the policy's
    states; such parts come after the others."""

    name: str = "state"
    key: str = "observation.state"
    kind: str = "vector"
    index: tuple[int, ...] | None = None
    role: str | None = None  # default by kind (see _DEFAULT_ROLE)
    transform: str | None = None
    quat_order: str = "wxyz"  # pose3d: the quaternion's order in the data
    obs_key: str | None = None
    obs_index: tuple[int, ...] | None = None
    obs_transform: str | None = None
    reference: Any = None
    policy: bool = True

    def __post_init__(self):
        where = f"state.{self.name}" if isinstance(self.name, str) else "state"
        if not isinstance(self.policy, bool):
            raise _fail(f"{where}.policy", "expected true or false", self.policy)
        _str(f"{where}.name", self.name)
        if self.name == NONE or "." in self.name:
            raise _fail(f"{where}.name", f"a part name without '.' and not {NONE!r}", self.name)
        _str(f"{where}.key", self.key)
        _str(f"{where}.kind", self.kind, PART_KINDS)
        object.__setattr__(self, "index", _ints(f"{where}.index", self.index))
        role = _DEFAULT_ROLE[self.kind] if self.role is None else self.role
        object.__setattr__(self, "role", _str(f"{where}.role", role, ROLES))
        _str(f"{where}.quat_order", self.quat_order, ("wxyz", "xyzw"))
        if self.obs_key is not None:
            _str(f"{where}.obs_key", self.obs_key)
        object.__setattr__(self, "obs_index", _ints(f"{where}.obs_index", self.obs_index))
        for name in ("transform", "obs_transform"):
            t = getattr(self, name)
            if t is not None:
                _str(f"{where}.{name}", t, TRANSFORMS)
                if TRANSFORMS[t] != self.kind:
                    raise _fail(f"{where}.kind", f"{name} {t!r} gives a {TRANSFORMS[t]!r} part",
                                self.kind)  # fmt: skip
        ref = self.reference
        if ref is not None and not isinstance(ref, str):
            try:
                pts = [(float(a), float(b)) for a, b in ref]
            except (TypeError, ValueError):
                raise _fail(f"{where}.reference", "expected a shape name or a list of [x, y] "
                            "points", ref) from None  # fmt: skip
            object.__setattr__(self, "reference", tuple(pts))
        elif isinstance(ref, str):
            _str(f"{where}.reference", ref, ("pusht-tee",))
        dim = PART_KINDS[self.kind]
        if dim is not None and self.index is not None and self.transform is None:
            if len(self.index) != dim:
                raise _fail(f"{where}.index", f"a {self.kind} part has {dim} coordinates",
                            list(self.index))  # fmt: skip
        if self.kind == "position" and self.index is not None and len(self.index) not in (2, 3):
            raise _fail(f"{where}.index", "a position has 2 or 3 coordinates", list(self.index))

    @property
    def env_key(self) -> str:
        return self.obs_key or self.key

    def to_dict(self) -> dict:
        d = {"name": self.name, "key": self.key, "kind": self.kind, "role": self.role}
        if self.index is not None:
            d["index"] = list(self.index)
        for k in ("transform", "obs_key", "obs_transform"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        if self.obs_index is not None:
            d["obs_index"] = list(self.obs_index)
        if self.reference is not None:
            r = self.reference
            d["reference"] = r if isinstance(r, str) else [list(x) for x in r]
        if self.kind == "pose3d":
            d["quat_order"] = self.quat_order
        if not self.policy:
            d["policy"] = False
        return d


@dataclass(frozen=True)
class TrackingDecl:
    """How a force action tracks GPI's displacement u per step (the maze's point mass):
    a = kp·lookahead·u + kd·(u/dt − v), v the `velocity` part (read from each
    observation, not in the policy's states), then clipped to the action's bounds."""

    velocity: str = ""
    kp: float = 1.0
    kd: float = 0.0
    lookahead: float = 1.0
    dt: float = 1.0

    def __post_init__(self):
        _str("action.tracking.velocity", self.velocity)
        for name in ("kp", "lookahead", "dt"):
            object.__setattr__(self, name, _number(f"action.tracking.{name}",
                                                   getattr(self, name), True))  # fmt: skip
        object.__setattr__(self, "kd", _number("action.tracking.kd", self.kd))

    def to_dict(self) -> dict:
        return {"velocity": self.velocity, "kp": self.kp, "kd": self.kd,
                "lookahead": self.lookahead, "dt": self.dt}  # fmt: skip


@dataclass(frozen=True)
class ActionDecl:
    """The action: dataset key `key`; `kind` "target" (where the driven parts should
    go: positions, joint targets) or "delta" (how far they move per step); `drives`:
    the parts whose coordinates the action's coordinates are, in order ("-": one
    coordinate that drives no part, e.g. a gripper command: it follows the demos);
    `low` / `high`: bounds the env action is clipped to (None: unbounded; the demos'
    actions are clipped to them too: the env executed the clipped command).

    A "delta" action may drive a pose3d part (an end effector): six coordinates, its
    position change in units of `position_scale` and its rotation as an axis-angle in
    units of `rotation_scale` (robosuite's OSC_POSE: 0.05 m and 0.5 rad); the
    attraction is the pull onto κ's pose in those units.

    `scale`: per action coordinate, the state units one action unit moves its driven
    coordinate by (joint targets normalised to [−1, 1]: each actuator's half range);
    the attraction is divided by it (None: 1).

    A "force" action (the env takes forces, not positions) drives one part's
    coordinates through `tracking` (`TrackingDecl`); the demos' velocities are their
    curves' steps (their forces do not give them)."""

    key: str = "action"
    kind: str = "target"
    drives: tuple[str, ...] = ()
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None
    position_scale: float = 1.0
    rotation_scale: float = 1.0
    scale: tuple[float, ...] | None = None
    tracking: TrackingDecl | None = None

    def __post_init__(self):
        _str("action.key", self.key)
        _str("action.kind", self.kind, ACTION_KINDS)
        t = self.tracking
        if t is not None and not isinstance(t, TrackingDecl):
            t = _build("action.tracking", TrackingDecl, _table("action.tracking", t))
            object.__setattr__(self, "tracking", t)
        if (self.kind == "force") != (t is not None):
            raise _fail("action.tracking", "a force action needs its tracking (and only "
                        "it)", None if t is None else t.to_dict())  # fmt: skip
        drives = (self.drives,) if isinstance(self.drives, str) else self.drives
        if not isinstance(drives, (list, tuple)) or any(
            not isinstance(p, str) or not p for p in drives
        ):
            raise _fail("action.drives", "expected a list of part names", self.drives)
        object.__setattr__(self, "drives", tuple(drives))
        for name in ("low", "high"):
            v = getattr(self, name)
            if v is not None:
                if not isinstance(v, (list, tuple)) or not v:
                    raise _fail(f"action.{name}", "expected a list of numbers", v)
                object.__setattr__(self, name, tuple(_number(f"action.{name}", x) for x in v))
        for name in ("position_scale", "rotation_scale"):
            object.__setattr__(self, name, _number(f"action.{name}", getattr(self, name), True))
        if self.scale is not None:
            if not isinstance(self.scale, (list, tuple)) or not self.scale:
                raise _fail("action.scale", "expected a list of numbers > 0", self.scale)
            scale = tuple(_number("action.scale", x, True) for x in self.scale)
            object.__setattr__(self, "scale", scale)
        if self.low is not None and self.high is not None:
            lo, hi = self.low, self.high
            if len(lo) != len(hi) or any(a > b for a, b in zip(lo, hi)):
                raise SpecError(f"action.low, action.high: expected bounds of one length "
                                f"with low <= high, got {list(lo)} and {list(hi)}")  # fmt: skip

    def to_dict(self) -> dict:
        d: dict = {"key": self.key, "kind": self.kind, "drives": list(self.drives)}
        for k in ("low", "high"):
            if getattr(self, k) is not None:
                d[k] = list(getattr(self, k))
        for k in ("position_scale", "rotation_scale"):
            if getattr(self, k) != 1.0:
                d[k] = getattr(self, k)
        if self.scale is not None:
            d["scale"] = list(self.scale)
        if self.tracking is not None:
            d["tracking"] = self.tracking.to_dict()
        return d


def _names(name: str, v: Any, empty: bool = True) -> tuple[str, ...]:
    if isinstance(v, str) or not isinstance(v, (list, tuple)) or (not v and not empty) or any(
        not isinstance(x, str) or not x for x in v
    ):
        raise _fail(name, "expected a list of names", v)
    return tuple(v)


@dataclass(frozen=True)
class ChainDecl:
    """One arm in the kinematics: the joints `part` (its coordinates are the MJCF
    `joints`, in order), the `site` its motion moves (the grasp point), the pose3d
    `object` part it approaches, and its `gripper` part (0 closed … 1 open) with the
    MJCF `fingers` joints set from it (closed + g · (open − closed)) and the
    `finger_geoms` whose contacts with the object count as touching it."""

    part: str = ""
    joints: tuple[str, ...] = ()
    site: str = ""
    object: str = ""
    gripper: str | None = None
    fingers: tuple[str, ...] = ()
    finger_closed: tuple[float, ...] = ()
    finger_open: tuple[float, ...] = ()
    finger_geoms: tuple[str, ...] = ()

    def __post_init__(self):
        for name in ("part", "site", "object"):
            _str(f"frame.kinematics.chain.{name}", getattr(self, name))
        where = f"frame.kinematics.chain[{self.part}]"
        object.__setattr__(self, "joints", _names(f"{where}.joints", self.joints, False))
        if self.gripper is not None:
            _str(f"{where}.gripper", self.gripper)
        for name in ("fingers", "finger_geoms"):
            object.__setattr__(self, name, _names(f"{where}.{name}", getattr(self, name)))
        for name in ("finger_closed", "finger_open"):
            v = getattr(self, name)
            if not isinstance(v, (list, tuple)):
                raise _fail(f"{where}.{name}", "expected a list of numbers", v)
            v = tuple(_number(f"{where}.{name}", x) for x in v)
            if len(v) != len(self.fingers):
                raise _fail(f"{where}.{name}", f"one value per finger joint "
                            f"({len(self.fingers)})", list(v))  # fmt: skip
            object.__setattr__(self, name, v)
        if self.fingers and self.gripper is None:
            raise _fail(f"{where}.fingers", "finger joints are set from a gripper part; "
                        "name it (gripper)", list(self.fingers))  # fmt: skip

    def to_dict(self) -> dict:
        d: dict = {"part": self.part, "joints": list(self.joints), "site": self.site,
                   "object": self.object}  # fmt: skip
        if self.gripper is not None:
            d["gripper"] = self.gripper
        for k in ("fingers", "finger_closed", "finger_open", "finger_geoms"):
            if getattr(self, k):
                d[k] = list(getattr(self, k))
        return d


@dataclass(frozen=True)
class KinematicsDecl:
    """Robot parts given as joints, moved in their objects' frames through an MJCF
    model (`gpi.kinematics`): `mjcf`, a file or "package:path/in/package"; one `chain`
    per arm; `bodies`, the MJCF body (with a free joint) of each object part; the
    damped-least-squares IK's `damping`, `iterations`, `rotation_length` (m per rad of
    orientation error) and `max_step` (rad per iteration); a chain holds its object
    from the step its gripper command falls below `close_below` with the object
    within `hold_radius` of its site and in contact, until it opens."""

    mjcf: str = ""
    chain: tuple[ChainDecl, ...] = ()
    bodies: dict = field(default_factory=dict)
    damping: float = 0.01
    iterations: int = 3
    rotation_length: float = 0.1
    max_step: float = 0.2
    close_below: float = 0.5
    hold_radius: float = 0.05

    def __post_init__(self):
        _str("frame.kinematics.mjcf", self.mjcf)
        chains = tuple(
            c if isinstance(c, ChainDecl)
            else _build("frame.kinematics.chain", ChainDecl,
                        _table("frame.kinematics.chain", c))  # fmt: skip
            for c in _list("frame.kinematics.chain", self.chain)
        )
        if not chains:
            raise SpecError("frame.kinematics.chain: expected at least one chain, got none")
        object.__setattr__(self, "chain", chains)
        bodies = _table("frame.kinematics.bodies", self.bodies)
        for k, v in bodies.items():
            _str(f"frame.kinematics.bodies.{k}", v)
        for c in chains:
            if c.object not in bodies:
                raise _fail("frame.kinematics.bodies", f"no body for the object {c.object!r} "
                            f"(chain {c.part!r})", dict(bodies))  # fmt: skip
        object.__setattr__(self, "bodies", dict(bodies))
        it = self.iterations
        if isinstance(it, bool) or not isinstance(it, int) or it < 1:
            raise _fail("frame.kinematics.iterations", "expected an integer >= 1", it)
        for name in ("damping", "rotation_length", "max_step", "hold_radius"):
            object.__setattr__(self, name, _number(f"frame.kinematics.{name}",
                                                   getattr(self, name), True))  # fmt: skip
        object.__setattr__(self, "close_below",
                           _number("frame.kinematics.close_below", self.close_below))  # fmt: skip

    def to_dict(self) -> dict:
        d: dict = {"mjcf": self.mjcf, "bodies": dict(self.bodies)}
        defaults = KinematicsDecl.__dataclass_fields__
        for k in ("damping", "iterations", "rotation_length", "max_step", "close_below",
                  "hold_radius"):  # fmt: skip
            if getattr(self, k) != defaults[k].default:
                d[k] = getattr(self, k)
        d["chain"] = [c.to_dict() for c in self.chain]
        return d


@dataclass(frozen=True)
class FrameDecl:
    """Where the robot part is measured: "world", or "object": the `robot` part (a
    position; default: the action's first driven part) in the frame of the `object`
    part's pose (pose2d: SE(2); pose3d: SE(3); position: a translation frame), for the
    distance, the progression and the attraction; the actions are mapped back with
    the current object's pose (appendix C.1).

    `rotation` false: a translation frame at the object's position (its orientation
    ignored). `distance` false: the distance and the progression stay in the world
    and only the attraction is taken in the object's frame (robomimic's arm): the pull
    is κ's robot position relative to κ's object, placed at this object, while κ
    approaches it, and onto κ's object position while κ holds it; with `rotation` (a
    pose3d object), κ's robot pose relative to κ's object's pose is turned onto this
    object's (position and orientation), and while held the orientation is pulled by
    the turn that brings this object to κ's object's orientation. Holding is read
    from the demos (`gpi.frames.hold_phases`): from the step the action coordinate
    `grasp_action` commands a close (> 0) with the object within `grasp_radius` of
    the robot part, until it opens.

    `kinematics` (`KinematicsDecl`): the robot parts are joints, and each arm's site
    moves in the frame of the object its chain names ("object"; "world": in world
    coordinates), mapped to joint targets by the MJCF model's IK; `object` and `robot`
    are then not given (ALOHA's arms)."""

    kind: str = "world"
    object: str | None = None
    robot: str | None = None
    rotation: bool = True
    distance: bool = True
    grasp_action: int | None = None
    grasp_radius: float | None = None
    kinematics: KinematicsDecl | None = None

    def __post_init__(self):
        _str("frame.kind", self.kind, FRAME_KINDS)
        for name in ("rotation", "distance"):
            if not isinstance(getattr(self, name), bool):
                raise _fail(f"frame.{name}", "expected true or false", getattr(self, name))
        if self.kinematics is not None:
            k = self.kinematics
            if not isinstance(k, KinematicsDecl):
                k = _build("frame.kinematics", KinematicsDecl, _table("frame.kinematics", k))
                object.__setattr__(self, "kinematics", k)
            for name in ("object", "robot", "grasp_action", "grasp_radius"):
                if getattr(self, name) is not None:
                    raise _fail(f"frame.{name}", "not with frame.kinematics (each chain names "
                                "its part and object)", getattr(self, name))  # fmt: skip
            return
        g = self.grasp_action
        if g is not None and (isinstance(g, bool) or not isinstance(g, int) or g < 0):
            raise _fail("frame.grasp_action", "expected an action coordinate index >= 0", g)
        if self.grasp_radius is not None:
            object.__setattr__(self, "grasp_radius",
                               _number("frame.grasp_radius", self.grasp_radius, True))  # fmt: skip
        if (g is None) != (self.grasp_radius is None):
            raise SpecError("frame.grasp_action, frame.grasp_radius: the hold switch needs "
                            f"both, got {g!r} and {self.grasp_radius!r}")  # fmt: skip
        if g is not None and self.distance:
            raise SpecError("frame.grasp_action: the hold switch is for an attraction-only "
                            "object frame (frame.distance = false); a distance measured in "
                            "the frame of a held object is not supported yet")  # fmt: skip
        for name in ("object", "robot"):
            v = getattr(self, name)
            if v is not None:
                _str(f"frame.{name}", v)
        if self.kind == "object" and self.object is None:
            raise SpecError("frame.object: the object frame needs the name of the object part")
        if self.kind == "world" and self.object is not None:
            raise _fail("frame.object", "only with frame.kind 'object'", self.object)

    def to_dict(self) -> dict:
        d = {k: v for k, v in (("kind", self.kind), ("object", self.object),
                               ("robot", self.robot)) if v is not None}  # fmt: skip
        for k, default in (("rotation", True), ("distance", True)):
            if getattr(self, k) != default:
                d[k] = getattr(self, k)
        for k in ("grasp_action", "grasp_radius"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        if self.kinematics is not None:
            d["kinematics"] = self.kinematics.to_dict()
        return d


@dataclass(frozen=True)
class TermDecl:
    """One metric term: `weight / scale · metric(x[part's coords], y[…])`. `coords`:
    "all" the part's coordinates, or of a pose its "position", "angle" (pose2d) or
    "rotation" (pose3d's quaternion); `part` may list several parts (their coordinates
    together, "all": one Euclidean distance over both arms' joints); `role`: "robot"
    (shapes the attraction; default for driven parts) or "env" (ranks demos only;
    default for the others)."""

    part: str | tuple[str, ...] = "state"
    metric: str = "euclidean"
    weight: float = 1.0
    scale: float = 1.0
    coords: str = "all"
    role: str | None = None
    name: str | None = None

    def __post_init__(self):
        if isinstance(self.part, (list, tuple)):
            if not self.part or any(not isinstance(p, str) or not p for p in self.part):
                raise _fail("metric.part", "expected a part name or a list of them", self.part)
            object.__setattr__(self, "part", tuple(self.part) if len(self.part) > 1
                               else self.part[0])  # fmt: skip
        where = f"metric[{self.label}]"
        if isinstance(self.part, str):
            _str(f"{where}.part", self.part)
        _str(f"{where}.metric", self.metric, METRIC_KINDS)
        object.__setattr__(self, "weight", _number(f"{where}.weight", self.weight, True))
        object.__setattr__(self, "scale", _number(f"{where}.scale", self.scale, True))
        _str(f"{where}.coords", self.coords, TERM_COORDS)
        if self.role is not None:
            _str(f"{where}.role", self.role, ("robot", "env"))
        if isinstance(self.part, tuple) and self.coords != "all":
            raise _fail(f"{where}.coords", "a term over several parts takes all of them",
                        self.coords)  # fmt: skip

    @property
    def parts(self) -> tuple[str, ...]:
        return self.part if isinstance(self.part, tuple) else (self.part,)

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        base = "+".join(self.parts) if isinstance(self.part, tuple) else str(self.part)
        return base if self.coords == "all" else f"{base}.{self.coords}"

    def to_dict(self) -> dict:
        part = list(self.part) if isinstance(self.part, tuple) else self.part
        d = {"part": part, "metric": self.metric, "weight": self.weight, "scale": self.scale,
             "coords": self.coords}  # fmt: skip
        for k in ("role", "name"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        return d


@dataclass(frozen=True)
class EnvDecl:
    """The Gymnasium env the policy acts in (`gpi eval env:ID`): `id`, `kwargs` for
    `gymnasium.make`, `package` (imported first: it registers the id), `obs_keys`:
    dataset key → the observation's key in a dict observation (default: the same
    name), `array_key`: the dataset key an array observation stands for (default: the
    state's only key), `max_steps` (None: the protocol's, else the env's limit),
    `protocols`: the registered task whose protocols (seeds, reset rules) apply
    (default: the task registered for this env id)."""

    id: str | None = None
    kwargs: dict = field(default_factory=dict)
    package: str | None = None
    obs_keys: dict = field(default_factory=dict)
    array_key: str | None = None
    max_steps: int | None = None
    protocols: str | None = None

    def __post_init__(self):
        for name in ("id", "package", "array_key", "protocols"):
            v = getattr(self, name)
            if v is not None:
                _str(f"env.{name}", v)
        _table("env.kwargs", self.kwargs)
        keys = _table("env.obs_keys", self.obs_keys)
        for k, v in keys.items():
            _str(f"env.obs_keys.{k}", v)
        m = self.max_steps
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise _fail("env.max_steps", "expected an integer >= 1", m)

    def to_dict(self) -> dict:
        d: dict = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and v != {}:
                d[f.name] = dict(v) if isinstance(v, dict) else v
        return d


@dataclass(frozen=True)
class SuccessDecl:
    """How an episode succeeds: "info" (`info[key]` true at some step), "reward" (the
    step reward >= `threshold` at some step) or "terminated" (the env terminated);
    `ends_episode` false: the episode runs on to the step limit (Adroit's)."""

    kind: str = "info"
    key: str = "is_success"
    threshold: float = 1.0
    ends_episode: bool = True

    def __post_init__(self):
        _str("success.kind", self.kind, SUCCESS_KINDS)
        _str("success.key", self.key)
        object.__setattr__(self, "threshold", _number("success.threshold", self.threshold))
        if not isinstance(self.ends_episode, bool):
            raise _fail("success.ends_episode", "expected true or false", self.ends_episode)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "key": self.key, "threshold": self.threshold}
        if not self.ends_episode:
            d["ends_episode"] = False
        return d


def _params(d: Any) -> GPIParams:
    if isinstance(d, GPIParams):
        return d
    d = dict(_table("gpi", d))
    runtime = d.pop("runtime", {})
    try:
        rt = RuntimeOptions(**_table("gpi.runtime", runtime))
    except TypeError as e:
        raise SpecError(f"gpi.runtime: {e}") from None
    except ValueError as e:
        raise SpecError(f"gpi.runtime.{e}") from None
    try:
        params = GPIParams().replace(**d, runtime=rt)
        # GPI's own checks (k, β, λ, weighting, projection, backend), before any fit
        params.policy(None, None)._check_params()
    except (TypeError, ValueError) as e:
        raise SpecError(f"gpi: {e}") from None
    return params


@dataclass(frozen=True)
class TaskSpec:
    """A task declaration (see the module doc); `TaskSpec()` is one Euclidean part over
    LeRobot's `observation.state`, driven by target actions, in the world frame."""

    name: str = "custom"
    state: tuple[Part, ...] = (Part(),)
    action: ActionDecl = field(default_factory=ActionDecl)
    frame: FrameDecl = field(default_factory=FrameDecl)
    metric: tuple[TermDecl, ...] = ()  # empty: one Euclidean term per part, weight 1
    # or the command line's form over the raw state (gpi.metrics.parse_metric_spec)
    metric_spec: str | None = None
    # the policy's states standardised on the demos (mean, std; constant coordinates
    # unscaled): coordinates of different units compared alike (Adroit's)
    standardize: bool = False
    # other names a dataset may give a key (the zarr's "state" is a gpi-npz file's
    # "observations"): tried in order where the file has no array of the key's name
    key_aliases: dict = field(default_factory=dict)
    gpi: GPIParams = field(default_factory=GPIParams)
    stop_at_end: bool = True
    env: EnvDecl = field(default_factory=EnvDecl)
    success: SuccessDecl = field(default_factory=SuccessDecl)

    def __post_init__(self):
        _str("name", self.name)
        parts = tuple(p if isinstance(p, Part) else _part(p) for p in _list("state", self.state))
        object.__setattr__(self, "state", parts)
        if not parts:
            raise SpecError("state: expected at least one part, got none")
        names = [p.name for p in parts]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise _fail("state", "part names must be distinct", dup)
        for name, cls in (("action", ActionDecl), ("frame", FrameDecl), ("env", EnvDecl),
                          ("success", SuccessDecl)):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, _build(name, cls, v))
            elif not isinstance(v, cls):
                raise _fail(name, "expected a table", v)
        terms = tuple(
            t if isinstance(t, TermDecl) else _build("metric", TermDecl, _table("metric", t))
            for t in _list("metric", self.metric)
        )
        object.__setattr__(self, "metric", terms)
        if self.metric_spec is not None:
            _str("metric_spec", self.metric_spec)
            if terms:
                raise SpecError("metric, metric_spec: give the terms or the spec, not both")
        object.__setattr__(self, "gpi", _params(self.gpi))
        if not isinstance(self.stop_at_end, bool):
            raise _fail("stop_at_end", "expected true or false", self.stop_at_end)
        if not isinstance(self.standardize, bool):
            raise _fail("standardize", "expected true or false", self.standardize)
        aliases = _table("key_aliases", self.key_aliases)
        for k, v in aliases.items():
            if not isinstance(v, (list, tuple)) or any(not isinstance(x, str) or not x for x in v):
                raise _fail(f"key_aliases.{k}", "expected a list of key names", v)
        object.__setattr__(self, "key_aliases", {k: tuple(v) for k, v in aliases.items()})
        if self.standardize and self.frame.kind != "world":
            raise SpecError("standardize: with the world frame only (a frame's "
                            "coordinates standardised before it applies: not supported "
                            "yet)")  # fmt: skip
        self._check_references()

    def _check_references(self) -> None:
        by_name = {p.name: p for p in self.state}
        self._check_policy_parts(by_name)
        drives = self.action.drives or (self.state[0].name,)
        object.__setattr__(self, "action", _replace(self.action, drives=tuple(drives)))
        for d in drives:
            if d != NONE and d not in by_name:
                raise _fail("action.drives", f"names no state part ({sorted(by_name)})", d)
        driven = [d for d in drives if d != NONE]
        if not driven:
            raise _fail("action.drives", "the action drives no state part", list(drives))
        if len(set(driven)) != len(driven):
            raise _fail("action.drives", "a part is driven twice", list(drives))
        for d in driven:
            p = by_name[d]
            pose_delta = p.kind == "pose3d" and self.action.kind == "delta"
            if p.transform is not None or (p.kind in ("pose2d", "pose3d") and not pose_delta):
                raise _fail("action.drives", "a driven part is a position, joints, a gripper "
                            "or a vector read as it is, or a pose3d part under delta actions "
                            f"({d} is a {p.kind} part)", d)  # fmt: skip
        for t in self.metric:
            for name in t.parts:
                if name not in by_name:
                    raise _fail(f"metric[{t.label}].part",
                                f"names no state part ({sorted(by_name)})", name)  # fmt: skip
            if len(t.parts) > 1:
                continue
            p = by_name[t.part]
            allowed = {"pose2d": ("all", "position", "angle"),
                       "pose3d": ("all", "position", "rotation")}.get(p.kind, ("all",))  # fmt: skip
            if t.coords not in allowed:
                raise _fail(f"metric[{t.part}].coords", f"a {p.kind} part offers {allowed}",
                            t.coords)  # fmt: skip
        f = self.frame
        if f.kinematics is not None:
            self._check_kinematics(by_name, driven)
        elif f.kind == "object":
            if f.object not in by_name:
                raise _fail("frame.object", f"names no state part ({sorted(by_name)})", f.object)
            obj = by_name[f.object]
            if obj.kind not in ("pose2d", "pose3d", "position"):
                raise _fail("frame.object", "the object part is a pose2d, pose3d or position",
                            f"{f.object} ({obj.kind})")  # fmt: skip
            robot = f.robot or driven[0]
            if robot not in by_name:
                raise _fail("frame.robot", f"names no state part ({sorted(by_name)})", robot)
            rk = by_name[robot].kind
            if rk != "position" and not (rk == "pose3d" and not f.distance):
                raise _fail("frame.robot", "the object frame moves a position part (or a "
                            "pose3d part's position with frame.distance = false)",
                            f"{robot} ({rk})")  # fmt: skip
            if robot not in driven:
                raise _fail("frame.robot", "the object frame's robot part is one the action "
                            f"drives ({driven})", robot)  # fmt: skip
            object.__setattr__(self, "frame", _replace(f, robot=robot))

    def _check_policy_parts(self, by_name: dict) -> None:
        """Parts outside the policy's states come last, and only the action reads them."""
        outside = [p.name for p in self.state if not p.policy]
        if outside and not self.state[0].policy:
            raise _fail("state", "the first part is in the policy's states", outside[0])
        first = next((i for i, p in enumerate(self.state) if not p.policy), len(self.state))
        late = [p.name for p in self.state[first:] if p.policy]
        if late:
            raise _fail(f"state.{late[0]}.policy", "parts outside the policy's states "
                        "(policy = false) come after every other part", True)  # fmt: skip
        for t in self.metric:
            for name in t.parts:
                if name in outside:
                    raise _fail(f"metric[{t.label}].part", "a part outside the policy's states "
                                "(policy = false) is in no metric term", name)  # fmt: skip
        for name in (self.frame.object, self.frame.robot, *self.action.drives):
            if name in outside:
                raise _fail(f"state.{name}.policy", "the frame's and the action's parts are "
                            "in the policy's states", False)  # fmt: skip
        t = self.action.tracking
        if t is not None:
            if t.velocity not in by_name:
                raise _fail("action.tracking.velocity",
                            f"names no state part ({sorted(by_name)})", t.velocity)  # fmt: skip
            if by_name[t.velocity].policy:
                raise _fail(f"state.{t.velocity}.policy", "the tracked velocity is read for "
                            "the action alone: policy = false", True)  # fmt: skip
            if self.frame.kind != "world":
                raise _fail("frame.kind", "a force action tracks in the world frame",
                            self.frame.kind)  # fmt: skip
        elif outside:
            raise _fail(f"state.{outside[0]}.policy", "only a force action's tracking reads "
                        "parts outside the policy's states", False)  # fmt: skip

    def _check_kinematics(self, by_name: dict, driven: list) -> None:
        k = self.frame.kinematics
        if self.action.kind != "target":
            raise _fail("action.kind", "frame.kinematics gives joint targets: 'target'",
                        self.action.kind)  # fmt: skip
        if self.standardize:
            raise SpecError("standardize: not with frame.kinematics (the model reads the "
                            "joints as they are)")  # fmt: skip
        seen = set()
        for c in k.chain:
            where = f"frame.kinematics.chain[{c.part}]"
            for field_, want in (("part", ("joints",)), ("object", ("pose3d",)),
                                 ("gripper", ("gripper",))):  # fmt: skip
                name = getattr(c, field_)
                if name is None:
                    continue
                if name not in by_name:
                    raise _fail(f"{where}.{field_}", f"names no state part ({sorted(by_name)})",
                                name)  # fmt: skip
                if by_name[name].kind not in want:
                    raise _fail(f"{where}.{field_}", f"expected a {want[0]} part",
                                f"{name} ({by_name[name].kind})")  # fmt: skip
            if c.part in seen:
                raise _fail("frame.kinematics.chain", "a joints part has two chains", c.part)
            seen.add(c.part)
            if c.part not in driven:
                raise _fail(f"{where}.part", f"the chain's joints are driven by the action "
                            f"({driven})", c.part)  # fmt: skip
            if by_name[c.object].quat_order != "wxyz":
                raise _fail(f"{where}.object", "the kinematics read wxyz quaternions "
                            "(quat_order)", by_name[c.object].quat_order)  # fmt: skip
        for name in k.bodies:
            if name not in by_name or by_name[name].kind != "pose3d":
                raise _fail("frame.kinematics.bodies", "keys are pose3d state parts", name)

    # -- reading and writing -----------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict) -> TaskSpec:
        d = dict(_table("spec", d))
        _unknown("spec", d, cls)
        return cls(**d)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "stop_at_end": self.stop_at_end,
            "standardize": self.standardize,
            "key_aliases": {k: list(v) for k, v in self.key_aliases.items()},
            "state": [p.to_dict() for p in self.state],
            "action": self.action.to_dict(),
            "frame": self.frame.to_dict(),
            "metric": [t.to_dict() for t in self.metric],
            "metric_spec": self.metric_spec,
            "gpi": self.gpi.to_dict(),
            "env": self.env.to_dict(),
            "success": self.success.to_dict(),
        }

    @classmethod
    def from_toml(cls, path: str | Path) -> TaskSpec:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as e:
            raise SpecError(f"{p}: cannot read the declaration ({e.strerror or e})") from None
        try:
            return cls.from_dict(loads_toml(text))
        except SpecError as e:
            raise SpecError(f"{p}: {e}") from None
        except ValueError as e:  # tomllib's TOMLDecodeError
            raise SpecError(f"{p}: not valid TOML ({e})") from None

    def to_toml(self) -> str:
        return dumps_toml(self.to_dict())

    def save(self, path: str | Path) -> Path:
        """Write the declaration as TOML (a temp file beside it, then a rename)."""
        return write_text(path, self.to_toml())

    def replace(self, **changes) -> TaskSpec:
        """A copy with fields changed; GPI's and the runtime's parameters may be given
        flat (k=1, horizon=8) as `TaskConfig.replace` takes them."""
        flat = {k: changes.pop(k) for k in list(changes) if k in GPI_NAMES}
        d = self.to_dict()
        for k, v in changes.items():
            if k not in d:
                raise SpecError(f"spec: unknown field {k!r}")
            d[k] = v.to_dict() if hasattr(v, "to_dict") else v
        if flat:
            d["gpi"] = _params(d["gpi"]).replace(**flat)
        return TaskSpec.from_dict(d)

    # -- what the declaration says about the state -------------------------------------
    def part(self, name: str) -> Part:
        for p in self.state:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def state_keys(self) -> list[str]:
        """The dataset keys the state is read from, in order of first use."""
        out: list[str] = []
        for p in self.state:
            if p.key not in out:
                out.append(p.key)
        return out


@functools.cache
def shipped_declaration(package: str, file: str) -> TaskSpec:
    """The declaration `file` that package `package` ships (its TOML as package data),
    read once: a TaskSpec is immutable."""
    with resources.as_file(resources.files(package).joinpath(file)) as f:
        return TaskSpec.from_toml(f)


def _list(name: str, v: Any) -> tuple:
    if isinstance(v, (Part, TermDecl, ChainDecl, dict)):
        v = [v]
    if not isinstance(v, (list, tuple)):
        raise _fail(name, "expected a list of tables", v)
    return tuple(v)


def _build(name: str, cls, d: dict):
    _unknown(name, d, cls)
    try:
        return cls(**d)
    except TypeError as e:
        raise SpecError(f"{name}: {e}") from None


def _part(d: Any) -> Part:
    d = _table("state", d)
    return _build(f"state.{d.get('name', '?')}", Part, d)


def _replace(obj, **changes):
    return replace(obj, **changes)


# -- TOML ---------------------------------------------------------------------------------
def loads_toml(text: str) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads(text)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise SpecError(f"toml: {v!r} cannot be written")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise SpecError(f"toml: a {type(v).__name__} ({v!r}) cannot be written")


def _key(k: str) -> str:
    bare = k and all(c.isalnum() or c in "_-" for c in k)
    return k if bare else _toml_value(k)


def dumps_toml(d: dict, prefix: str = "") -> str:
    """TOML for a dict of scalars, lists, tables and lists of tables (None: left out)."""
    lines, tables, arrays = [], [], []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict) and v:
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        else:
            lines.append(f"{_key(k)} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{prefix}{_key(k)}"
        body = dumps_toml(v, f"{name}.")
        out += f"\n\n[{name}]\n{body}" if body.strip() else ""
    for k, items in arrays:
        name = f"{prefix}{_key(k)}"
        for item in items:
            out += f"\n\n[[{name}]]\n" + dumps_toml(item, f"{name}.")
    return out.strip("\n") + ("\n" if not prefix else "")
