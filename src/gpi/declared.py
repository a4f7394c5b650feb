"""GPI on a declared task (`gpi.spec.TaskSpec`): fit on a dataset, save, load, act.

`fit_declared(data, spec)` reads the declared state parts and the action from any
dataset `gpi.data.load_demos` reads, builds the policy's states in the declared frame
and fits GPI; `save_declared` writes one policy file (npz + JSON header, no pickle)
that carries the declaration; `load(path)` returns the one GPI controller
(`gpi.control.GPIController`) with the declaration's adapter and runtime, which acts on
env observations (an array, or a dict of arrays by key, as Gymnasium and LeRobot
give them), for any number of envs.

The *raw state* is the declared parts concatenated in order (a pose2d part is x, y,
θ; a pose3d part x, y, z and a wxyz quaternion, whatever order the data used). The
policy's states are the raw state with the frame applied: in the object frame the
robot part is replaced by its coordinates in the object's frame (SE(2) for a pose2d
object, SE(3) for pose3d, a translation for a position). Actions become velocities
of the driven parts in that frame (target − state, or the delta), and are mapped
back to env actions the same way (`DeclaredAdapter.env_action`), clipped to the
declared bounds.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, replace

import numpy as np

from gpi.control import Adapter, GPIController
from gpi.data import load_demos
from gpi.data.types import DataError
from gpi.demos import real_array
from gpi.flows import compose
from gpi.frames import (
    from_frame,
    hold_phases,
    pose2d_from_keypoints,
    quat_conjugate,
    quat_log_axis_angle,
    quat_multiply,
    quat_wxyz_to_matrix,
    rotate,
    se2_from_frame,
    se2_to_frame,
    to_frame,
)
from gpi.kinematics import Chain, KinematicFrame, MujocoChains
from gpi.metrics import (
    Angle,
    AxialAngle,
    Cosine,
    Euclidean,
    Quaternion,
    StateMetric,
    Term,
    parse_metric_spec,
)
from gpi.policy import GPIPolicy
from gpi.policy_file import read_policy_metadata
from gpi.registry import load_task_policy_file, task_of_policy_file
from gpi.spec import NONE, SpecError, TaskSpec, TermDecl

__all__ = [
    "DeclaredAdapter",
    "Layout",
    "POLICY_KIND",
    "declared_metric",
    "fit_declared",
    "fit_episodes",
    "load",
    "load_declared",
    "chain_objects",
    "term_coords",
    "mujoco_chain_arguments",
    "read_declaration",
    "controller_of",
    "declared_policy",
    "read_dataset",
    "read_parts",
    "read_state",
    "save_declared",
]

POLICY_KIND = "declared"  # the policy file's metadata "kind"
_METRICS = {"euclidean": Euclidean, "angle": Angle, "axial_angle": AxialAngle,
            "quaternion": Quaternion, "cosine": Cosine}  # fmt: skip
# named reference shapes for the keypoint transform ("module:function" → (P, 2))
REFERENCES = {"pusht-tee": "gpi.tasks.pusht.lerobot:tee_keypoints_local"}


@dataclass(frozen=True)
class Layout:
    """Where each part sits in the raw state: name → (start, stop); `dim`: its width;
    `policy_dim`: the width of the policy's states, the raw state's first coordinates
    (the parts outside them, `Part.policy` false, come last)."""

    slices: dict
    dim: int
    policy_dim: int = -1

    def __post_init__(self):
        if self.policy_dim < 0:
            object.__setattr__(self, "policy_dim", self.dim)

    @classmethod
    def of(cls, spec: TaskSpec, widths: dict) -> Layout:
        out, at, policy = {}, 0, 0
        for p in spec.state:
            w = int(widths[p.name])
            out[p.name] = (at, at + w)
            at += w
            policy += w if p.policy else 0
        return cls(out, at, policy)

    @classmethod
    def indexed(cls, spec: TaskSpec) -> Layout:
        """The layout of a declaration whose every part names its coordinates
        (`index`): the shipped tasks' (their widths known before any data)."""
        missing = [p.name for p in spec.state if p.index is None]
        if missing:
            raise SpecError(f"state.{missing[0]}.index: needed to lay out the state "
                            "without data")  # fmt: skip
        return cls.of(spec, {p.name: len(p.index) for p in spec.state})

    def idx(self, name: str) -> np.ndarray:
        a, b = self.slices[name]
        return np.arange(a, b)

    def widths(self) -> dict:
        return {k: b - a for k, (a, b) in self.slices.items()}


# -- reading parts -----------------------------------------------------------------------
def _reference(part, values: np.ndarray | None) -> np.ndarray:
    """The keypoints of a pose2d part in its own frame: a named shape, or the first row
    of the data centred on its centroid (θ = 0 there)."""
    ref = part.reference
    if isinstance(ref, str):
        module, name = REFERENCES[ref].split(":")
        return np.asarray(getattr(importlib.import_module(module), name)(), np.float64)
    if ref is not None:
        return np.asarray(ref, np.float64).reshape(-1, 2)
    if values is None:
        raise SpecError(f"state.{part.name}.reference: the keypoints' own shape is needed")
    first = np.asarray(values[0], np.float64).reshape(-1, 2)
    return first - first.mean(0)


def _transform(part, values: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
    if part.transform == "pose2d_from_keypoints":
        return pose2d_from_keypoints(values, reference)
    raise SpecError(f"state.{part.name}.transform: unknown {part.transform!r}")


# LeRobot's names of Gymnasium's observation keys (lerobot.envs.utils.preprocess_observation):
# a declaration names either, and reads a gym env's dict and a LeRobot batch alike
LEROBOT_KEYS = {"agent_pos": "observation.state", "environment_state":
                "observation.environment_state", "pixels": "observation.image"}  # fmt: skip
_GYM_KEYS = {v: k for k, v in LEROBOT_KEYS.items()}


def _present_key(arrays: dict, key: str) -> str:
    """`key`, or its Gymnasium / LeRobot twin where `arrays` holds that one instead."""
    if key not in arrays:
        other = LEROBOT_KEYS.get(key) or _GYM_KEYS.get(key)
        return other if other in arrays else key
    return key


def _obs_key(spec: TaskSpec, part) -> str:
    """The env observation's key holding `part`: its obs_key, else the env's obs_keys
    mapping of its dataset key, else that key."""
    return part.obs_key or spec.env.obs_keys.get(part.key, part.key)


def _part_values(part, arrays: dict, where: str, key: str, index, transform: bool,
                 reference=None) -> np.ndarray:  # fmt: skip
    key = _present_key(arrays, key)
    if key not in arrays:
        raise ValueError(f"{where}: no key {key!r} for state part {part.name!r}; "
                         f"it has {sorted(arrays)}")  # fmt: skip
    v = real_array(arrays[key], f"{where}[{key!r}]")
    v = v.reshape(len(v), -1) if v.ndim > 1 else v.reshape(1, -1)
    if index is not None:
        if max(index) >= v.shape[1]:
            raise ValueError(f"{where}: state part {part.name!r} takes coordinates "
                             f"{list(index)} of {key!r}, which has {v.shape[1]}")  # fmt: skip
        v = v[:, list(index)]
    if transform and part.transform is not None:
        v = _transform(part, v, reference)
    if part.kind == "pose3d":
        if v.shape[1] != 7:
            raise ValueError(f"{where}: pose3d part {part.name!r}: expected 7 values "
                             f"(position, quaternion), got {v.shape[1]}")  # fmt: skip
    if part.kind == "pose2d" and v.shape[1] != 3:
        raise ValueError(f"{where}: pose2d part {part.name!r}: expected x, y, θ (3 values), "
                         f"got {v.shape[1]}")  # fmt: skip
    return v


def read_parts(spec: TaskSpec, arrays: dict, side: str = "data",
               references: dict | None = None) -> list[np.ndarray]:  # fmt: skip
    """Each declared part's values (B, w) from `arrays` (key → (B, …)): the dataset's
    keys (side "data": key, index, transform) or an env observation's (side "env": the
    part's obs_key, else the env's obs_keys mapping of its key; obs_index and
    obs_transform, which default to the dataset's index and transform when the
    observation holds the same key)."""
    cols = []
    refs = references or {}
    for p in spec.state:
        if side == "data":
            key, index, transform = p.key, p.index, p.transform
        else:
            key = _obs_key(spec, p)
            same = p.obs_key is None
            index = p.obs_index if p.obs_index is not None or not same else p.index
            transform = p.obs_transform if p.obs_transform is not None or not same else p.transform
        part = _with_transform(p, transform)
        where = "data" if side == "data" else "observation"
        cols.append(_part_values(part, arrays, where, key, index, transform is not None,
                                 refs.get(p.name)))  # fmt: skip
    n = {len(c) for c in cols}
    if len(n) != 1:
        raise ValueError(f"{side}: the state parts have different numbers of rows {sorted(n)}")
    return cols


def read_state(spec: TaskSpec, arrays: dict, side: str = "data", layout: Layout | None = None,
               references: dict | None = None) -> np.ndarray:  # fmt: skip
    """The raw state (B, n): the parts of `read_parts` concatenated in order; with
    `layout`, their widths checked against the fitted ones."""
    cols = read_parts(spec, arrays, side, references)
    if layout is not None:
        widths = {p.name: c.shape[1] for p, c in zip(spec.state, cols)}
        if widths != layout.widths():
            raise ValueError(f"{side}: the state parts have widths {widths}, the policy was "
                             f"fitted on {layout.widths()}")  # fmt: skip
    # C order, as a dataset's own state array: reductions over states (the demos' mean
    # and spread, `standardize`) sum in the same order as on that array
    return np.ascontiguousarray(np.concatenate(cols, axis=1))


def _slice_of(idx: np.ndarray):
    """`idx` as a slice where its coordinates are contiguous and increasing, else as
    it is."""
    idx = np.asarray(idx, np.intp)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def _is_slice(idx, start: int, stop: int) -> bool:
    return isinstance(idx, slice) and idx == slice(start, stop)


def chain_objects(spec: TaskSpec) -> list[str]:
    """The objects `spec.frame.kinematics`' chains approach, in state order."""
    k = spec.frame.kinematics
    return [p.name for p in spec.state if any(c.object == p.name for c in k.chain)]


def mujoco_chain_arguments(spec: TaskSpec, layout: Layout) -> dict:
    """`gpi.kinematics.MujocoChains`' arguments for the chains `spec.frame.kinematics`
    declares, as coordinates of the raw state `layout`."""
    k = spec.frame.kinematics
    if k is None:
        raise SpecError("frame.kinematics: the declaration has none")
    chains = []
    for c in k.chain:
        idx = layout.idx(c.part)
        if idx.size != len(c.joints):
            raise SpecError(f"frame.kinematics.chain[{c.part}].joints: {len(c.joints)} "
                            f"joint names for the part's {idx.size} coordinates")  # fmt: skip
        grip = None
        if c.gripper is not None:
            g = layout.idx(c.gripper)
            if g.size != 1:
                raise SpecError(f"frame.kinematics.chain[{c.part}].gripper: {c.gripper!r} "
                                f"has {g.size} coordinates, expected 1")  # fmt: skip
            grip = int(g[0])
        chains.append(Chain(c.joints, tuple(int(i) for i in idx), c.site, grip, c.fingers,
                            c.finger_closed, c.finger_open, c.finger_geoms))  # fmt: skip
    objects = [(k.bodies[o], int(layout.idx(o)[0])) for o in chain_objects(spec)]
    return {"mjcf": k.mjcf, "chains": chains, "objects": objects, "damping": k.damping,
            "iterations": k.iterations, "rotation_length": k.rotation_length,
            "max_step": k.max_step}  # fmt: skip


def _with_transform(part, transform):
    return part if part.transform == transform else replace(part, transform=transform)


# -- the metric --------------------------------------------------------------------------
def term_coords(part, coords: str, idx: np.ndarray) -> tuple[int, ...]:
    if coords == "all":
        return tuple(int(i) for i in idx)
    if coords == "position":
        return tuple(int(i) for i in idx[: 2 if part.kind == "pose2d" else 3])
    if coords == "angle":
        return (int(idx[2]),)
    return tuple(int(i) for i in idx[3:7])  # rotation


def declared_metric(spec: TaskSpec, layout: Layout, names: list | None = None) -> StateMetric:
    """The declaration's StateMetric over the raw state: each term weight / scale (a
    driven part's term a "robot" term, the others "env"); `metric_spec`: the command
    line's form, over the raw state's coordinates or feature `names`; neither: one
    Euclidean term per part (a pose3d part's position, and its rotation by the
    quaternion geodesic), weight 1."""
    if spec.metric_spec is not None:
        return parse_metric_spec(spec.metric_spec, layout.policy_dim, names)
    driven = set(spec.action.drives) - {NONE}
    terms = spec.metric
    if not terms:
        terms = tuple(
            TermDecl(
                part=p.name,
                metric="quaternion" if p.kind == "pose3d" else "euclidean",
                coords="all",
            )  # fmt: skip
            for p in spec.state
            if p.kind != "pose3d" and p.policy
        ) + tuple(
            t
            for p in spec.state
            if p.kind == "pose3d"
            for t in (
                TermDecl(part=p.name, coords="position"),
                TermDecl(part=p.name, metric="quaternion", coords="rotation"),
            )  # fmt: skip
        )
    out = []
    for t in terms:
        if len(t.parts) > 1:  # several parts' coordinates together
            idx = tuple(int(i) for p in t.parts for i in layout.idx(p))
        else:
            idx = term_coords(spec.part(t.part), t.coords, layout.idx(t.part))
        role = t.role or ("robot" if set(t.parts) & driven else "env")
        metric = _METRICS[t.metric]()
        if not metric.has_pull:
            role = "env"
        out.append(Term(t.label, idx, metric, t.weight / t.scale, role))
    return StateMetric(out, layout.policy_dim)


# -- the adapter -------------------------------------------------------------------------
class DeclaredAdapter(Adapter):
    """The declaration as a GPI controller's adapter: env observations → raw state →
    policy states (the frame); velocities ↔ env actions. `side` "data": observations
    are read by the dataset's keys instead of the env's (`gpi validate` replays
    held-out demos)."""

    def __init__(self, spec: TaskSpec, layout: Layout, references: dict | None = None,
                 side: str = "env", standard: tuple | None = None):  # fmt: skip
        if side not in ("env", "data"):
            raise ValueError(f"side: expected 'env' or 'data', got {side!r}")
        self.spec, self.layout, self.side = spec, layout, side
        # (mean, scale) of the raw state on the demos (spec.standardize), else None
        self.standard = None if standard is None else tuple(np.asarray(v, np.float64)
                                                            for v in standard)  # fmt: skip
        if spec.standardize and self.standard is None:
            raise SpecError("standardize: the demos' mean and scale are needed (fit first)")
        self.references = dict(references or {})
        for p in spec.state:  # a declared shape (named or given) needs no data
            if p.reference is not None and p.name not in self.references:
                self.references[p.name] = _reference(p, None)
        # per action coordinate, the raw-state coordinate it drives (−1: none); a pose3d
        # part under delta actions takes six: its position, then an axis-angle rotation
        # (no state coordinate: its pull is composed here, `_pose_pulls`)
        cols: list[int] = []
        self.pose_parts: list[tuple] = []  # (quaternion coords, xyzw?, rotation action coords)
        pose_names: list[str] = []
        for name in spec.action.drives:
            if name == NONE:
                cols.append(-1)
                continue
            idx = layout.idx(name)
            part = spec.part(name)
            if part.kind == "pose3d":
                at = len(cols)
                self.pose_parts.append((idx[3:7], part.quat_order == "xyzw",
                                        np.arange(at + 3, at + 6)))  # fmt: skip
                pose_names.append(name)
                cols += idx[:3].tolist() + [-1] * 3
            else:
                cols += idx.tolist()
        self.actuated = np.asarray(cols, np.int64)  # per action coordinate (−1: none)
        self.driven = self.actuated >= 0
        f = spec.frame
        # joints moved through the model's kinematics (`gpi.kinematics`; ALOHA's arms)
        self.kinematic = None if f.kinematics is None else self._kinematic_frame(f)
        self.object_frame = f.kind == "object" and f.distance and self.kinematic is None
        # the attraction alone in the object's frame, hold phases included (robomimic's)
        self.attraction_frame = f.kind == "object" and not f.distance and self.kinematic is None
        # env_action composes pulls from the runtime's last query
        self._composes_pulls = (bool(self.pose_parts) or self.attraction_frame
                                or self.kinematic is not None)  # fmt: skip
        self.needs_query = self._composes_pulls
        self.hold_ = None
        if f.kind == "object" and self.kinematic is None:
            robot = spec.part(f.robot)
            self.robot = layout.idx(f.robot)[: 3 if robot.kind == "pose3d" else None]
            obj = spec.part(f.object)
            self.obj_kind, self.obj = obj.kind, layout.idx(f.object)
            if not f.rotation and obj.kind in ("pose2d", "pose3d"):  # a translation frame
                self.obj_kind, self.obj = "position", self.obj[: 2 if obj.kind == "pose2d" else 3]
            if obj.kind == "position" and len(self.obj) != len(self.robot):
                raise SpecError(f"frame: robot part {f.robot!r} has {len(self.robot)} "
                                f"coordinates, object position {f.object!r} "
                                f"{len(self.obj)}")  # fmt: skip
            if obj.kind == "pose2d" and len(self.robot) != 2:
                raise SpecError(f"frame: a pose2d object frame moves a 2-D position; "
                                f"{f.robot!r} has {len(self.robot)} coordinates")  # fmt: skip
            if obj.kind == "pose3d" and len(self.robot) != 3:
                raise SpecError(f"frame: a pose3d object frame moves a 3-D position; "
                                f"{f.robot!r} has {len(self.robot)} coordinates")  # fmt: skip
            # where the robot's coordinates sit among the action's
            pos = {int(c): j for j, c in enumerate(self.actuated)}
            self.robot_u = np.asarray([pos[int(c)] for c in self.robot], np.int64)
            # an attraction-only frame at a pose3d object with its rotation: κ's robot
            # pose relative to κ's object's pose, turned onto this object's
            self._turned_pose = None
            if self.attraction_frame and self.obj_kind == "pose3d":
                self._turned_pose = pose_names.index(f.robot) if f.robot in pose_names else -1
                self._obj_quat_xyzw = obj.quat_order == "xyzw"
            if f.grasp_action is not None and f.grasp_action >= self.actuated.size:
                raise SpecError(f"frame.grasp_action: {f.grasp_action} is no coordinate of the "
                                f"{self.actuated.size}-D action")  # fmt: skip
        a = spec.action
        self.low = None if a.low is None else np.asarray(a.low, np.float64)
        self.high = None if a.high is None else np.asarray(a.high, np.float64)
        for name, b in (("low", self.low), ("high", self.high)):
            if b is not None and b.size != self.actuated.size:
                raise SpecError(f"action.{name}: {b.size} bounds for {self.actuated.size} "
                                "action coordinates")  # fmt: skip
        # the policy's states: the raw state's first coordinates (None: all of it)
        self._policy = None if layout.policy_dim == layout.dim else slice(0, layout.policy_dim)
        if self.standard is not None:  # of the policy's coordinates (the demos' raw states')
            self._policy_standard = tuple(v[: layout.policy_dim] for v in self.standard)
        self.tracking = a.tracking
        if a.tracking is not None:
            self.velocity = layout.idx(a.tracking.velocity)
            if (len(a.drives) != 1 or a.drives[0] == NONE
                    or self.velocity.size != self.actuated.size):  # fmt: skip
                raise SpecError(f"action.tracking.velocity: a force action drives one part "
                                f"and tracks its velocity, of as many coordinates; it drives "
                                f"{list(a.drives)} ({self.actuated.size}), the velocity "
                                f"{a.tracking.velocity!r} has {self.velocity.size}")  # fmt: skip
        self._fast_paths()

    def _fast_paths(self) -> None:
        """What every step indexes, as slices where the coordinates are contiguous (a
        slice reads faster than a list of indices: the same values), and the columns of
        an array observation that give the raw state where one array holds every part
        untransformed (`observe` then takes them in one gather)."""
        m = self.actuated.size
        self._driven_at = _slice_of(np.flatnonzero(self.driven))
        self._driven_cols = _slice_of(self.actuated[self.driven])
        self._all_driven = _is_slice(self._driven_at, 0, m)  # the action is the driven parts'
        if self.object_frame:
            self._robot_s, self._robot_u_s = _slice_of(self.robot), _slice_of(self.robot_u)
            self._obj_s = _slice_of(self.obj)
            self._robot_is_action = _is_slice(self._robot_u_s, 0, m)
        self._gather = None
        if self.side != "env":
            return
        try:
            key = self._array_key()
        except ValueError:
            return
        cols: list[int] = []
        for p in self.spec.state:
            same = p.obs_key is None
            index = p.obs_index if p.obs_index is not None or not same else p.index
            transform = (p.obs_transform if p.obs_transform is not None or not same
                         else p.transform)  # fmt: skip
            if (_obs_key(self.spec, p) != key or transform is not None or index is None
                    or len(index) != len(self.layout.idx(p.name))):  # fmt: skip
                return
            cols += list(index)
        self._gather = np.asarray(cols, np.intp)
        self._gather_min_width = int(self._gather.max()) + 1

    def _kinematic_frame(self, f):
        """The declared chains on their MJCF model, as raw-state coordinates."""
        k = f.kinematics
        try:
            kin = MujocoChains(**mujoco_chain_arguments(self.spec, self.layout))
        except ValueError as e:
            raise SpecError(str(e)) from None
        objects = chain_objects(self.spec)
        return KinematicFrame(kin, [objects.index(c.object) for c in k.chain], f.kind,
                              self.spec.gpi, close_below=k.close_below,
                              hold_radius=k.hold_radius)  # fmt: skip

    # observations → raw state
    def _first_key(self, arrays: dict) -> str:
        """The key of the first state part in `arrays` (the dataset's or the env's)."""
        first = self.spec.state[0]
        key = first.key if self.side == "data" else _obs_key(self.spec, first)
        return _present_key(arrays, key)

    def n_rows(self, obs) -> int:
        """How many envs an observation (array or dict of arrays) is for."""
        if isinstance(obs, dict):
            v = obs.get(self._first_key(obs))
            return 1 if v is None or np.ndim(v) <= 1 else len(v)
        return 1 if np.ndim(obs) <= 1 else len(obs)

    def observe(self, obs) -> tuple[np.ndarray, bool]:
        if (self._gather is not None and isinstance(obs, np.ndarray) and obs.dtype.kind == "f"
                and obs.ndim in (1, 2) and obs.shape[-1] >= self._gather_min_width):  # fmt: skip
            # every part's columns of the one array: read_state's values, in one gather
            single = obs.ndim == 1
            X = (obs[None] if single else obs)[:, self._gather]
            return X.astype(np.float64, copy=False), single
        if isinstance(obs, dict):
            arrays = obs
            key = self._first_key(arrays)
            single = key in arrays and np.ndim(arrays[key]) == 1
        else:
            arr = np.asarray(obs)
            arrays = {self._array_key(): arr}
            single = arr.ndim == 1
        if single:
            arrays = {k: np.asarray(v)[None] for k, v in arrays.items()}
        X = read_state(self.spec, arrays, self.side, self.layout, self.references)
        return X, single

    def _array_key(self) -> str:
        env = self.spec.env
        if self.side == "data":
            keys = self.spec.state_keys
            if len(keys) != 1:
                raise ValueError(f"observation: an array, but the state is read from the keys "
                                 f"{keys}; pass a dict")  # fmt: skip
            return keys[0]
        if env.array_key:
            return env.array_key
        keys = {_obs_key(self.spec, p) for p in self.spec.state}
        if len(keys) != 1:
            raise ValueError(f"observation: an array, but the state is read from the keys "
                             f"{sorted(keys)}; set env.array_key or pass a dict")  # fmt: skip
        return keys.pop()

    def attraction_gain(self) -> list[float] | None:
        """GPIPolicy's attraction gain per action coordinate: a pose part's position in
        action units (1 / position_scale; 0 where the object frame's pull is composed
        here), nothing on rotations and undriven coordinates; None: 1 everywhere."""
        a = self.spec.action
        if (not self.pose_parts and not self.attraction_frame and a.scale is None
                and self.standard is None):  # fmt: skip
            return None
        if a.scale is not None and len(a.scale) != self.actuated.size:
            raise SpecError(f"action.scale: {len(a.scale)} values for {self.actuated.size} "
                            "action coordinates")  # fmt: skip
        gain = np.where(self.driven, 1.0, 0.0)
        for j in np.flatnonzero(self.driven):  # a pull Δz on coordinate c: σ_c Δz / scale
            numer = 1.0 if self.standard is None else float(self.standard[1][self.actuated[j]])
            gain[j] = numer / (1.0 if a.scale is None else a.scale[j])
        pose_pos = np.zeros(self.actuated.size, bool)
        for _, _, rot in self.pose_parts:
            pose_pos[rot - 3] = True
        gain[pose_pos] = 1.0 / self.spec.action.position_scale
        if self.attraction_frame:
            gain[self.robot_u] = 0.0
        return gain.tolist()

    def prepare(self, policy: GPIPolicy) -> None:
        """Per demo state, whether the robot holds the object (`gpi.frames.hold_phases`):
        the grasp coordinate of the demo's command closed (> 0) with the object within
        grasp_radius of the robot part."""
        f = self.spec.frame
        if self.kinematic is not None:  # site poses and hold phases, per demo state
            d = policy.demos_
            offsets = np.asarray(d.actions, np.float64)[:, self.driven]
            self.kinematic.prepare(d.states, offsets, self.actuated[self.driven], d.starts,
                                   d.ends)  # fmt: skip
            return
        if not self.attraction_frame or f.grasp_action is None:
            self.hold_ = None
            return
        d = policy.demos_
        closed = policy.tangent_actions_[:, f.grasp_action] > 0.0
        obj = self.obj[: len(self.robot)]
        near = np.linalg.norm(d.states[:, obj] - d.states[:, self.robot], axis=1) < f.grasp_radius
        self.hold_ = np.zeros(d.n_states)
        for a, b in zip(d.starts.tolist(), d.ends.tolist()):
            self.hold_[a:b] = hold_phases(closed[a:b], near[a:b])

    def _pose_pulls(self, runtime, u: np.ndarray) -> np.ndarray:
        """u with the pulls composed from the runtime's last query (`compose_pulls`)."""
        return self.compose_pulls(runtime.last_input, u, runtime.last_query,
                                  runtime.policy.demos_)  # fmt: skip

    def compose_pulls(self, X: np.ndarray, u: np.ndarray, q, demos) -> np.ndarray:
        """u (B, m) with the pulls composed from query `q` at states X (the same K
        neighbours and weights; `demos`: the policy's): `neighbour_pulls`, each
        weighted by the neighbours' weights and its gain."""
        action = np.array(u, dtype=np.float64, copy=True)
        for cols, gain, pull in self.neighbour_pulls(X, q, demos):
            action[:, cols] += gain * compose(q.weight, pull)
        return action

    def neighbour_pulls(self, X: np.ndarray, q, demos) -> list[tuple]:
        """Per pull, (its action coordinates, its gain, (B, K, c) per neighbour in the
        action's units): each driven pose's rotation toward κ's orientation
        (axis-angle / rotation_scale; gain λ2's on rotations), and in an
        attraction-only object frame the robot position's pull (/ position_scale;
        gain λ2): κ's position relative to κ's object placed at this object while κ
        approaches it, onto κ's object position while κ holds it. With the object's
        rotation (frame.rotation, a pose3d object), κ's pose relative to κ's object's
        pose is turned onto this object's, and holding, the rotation pull is the turn
        that brings this object to κ's object's orientation."""
        a, g = self.spec.action, self.spec.gpi
        out = []
        h = None  # per neighbour, whether κ holds the object (1) or approaches it (0)
        if self.attraction_frame and self.hold_ is not None:
            flat = np.rint(demos.starts[q.demo] + q.index).astype(np.int64)  # κ's state
            h = self.hold_[flat][..., None]
        turned = self.attraction_frame and self._turned_pose is not None
        if turned:  # the rotation carrying κ's object onto this one, q_o ⊗ q_oκ⁻¹ (xyzw)
            quat = self.obj[3:7] if self._obj_quat_xyzw else self.obj[[4, 5, 6, 3]]
            q_ok = q.point[..., quat]
            q_o = np.broadcast_to(X[:, None, quat], q_ok.shape)
            rel = quat_multiply(q_o, quat_conjugate(q_ok))
        for j, (quat, xyzw, rot_u) in enumerate(self.pose_parts):
            order = quat if xyzw else quat[[1, 2, 3, 0]]  # robosuite's xyzw for the log
            target = q.point[..., order]
            if turned and j == self._turned_pose:
                rot = quat_log_axis_angle(quat_multiply(rel, target), X[:, None, order])
                if h is not None:
                    rot = (1.0 - h) * rot + h * quat_log_axis_angle(q_ok, q_o)
            else:
                rot = quat_log_axis_angle(target, X[:, None, order])
            out.append((rot_u, g.rotation_gain, rot / a.rotation_scale))
        if self.attraction_frame:
            obj = self.obj[: len(self.robot)]
            p_k, o_k = q.point[..., self.robot], q.point[..., obj]
            p, o = X[:, None, self.robot], X[:, None, obj]
            offset = p_k - o_k  # κ's robot position relative to κ's object
            if turned:
                R = quat_wxyz_to_matrix(rel[..., [3, 0, 1, 2]])
                offset = np.einsum("...ij,...j->...i", R, offset)
            pull = offset - (p - o)
            if h is not None:
                pull = (1.0 - h) * pull + h * (o_k - o)
            out.append((self.robot_u, g.lambda2, pull / a.position_scale))
        return out

    # the frame
    def _pose(self, X):
        o = X[..., self._obj_s]
        if self.obj_kind == "pose2d":
            return o[..., 0:2], o[..., 2]
        if self.obj_kind == "pose3d":
            quat = o[..., 3:7]
            if self.spec.part(self.spec.frame.object).quat_order == "xyzw":
                quat = quat[..., [3, 0, 1, 2]]
            return o[..., 0:3], quat_wxyz_to_matrix(quat)
        return o, None

    def features(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if self._policy is not None:  # the parts outside the policy's states left out
            X = X[..., self._policy]
        if self.standard is not None:  # the world frame (checked by the spec)
            return (X - self._policy_standard[0]) / self._policy_standard[1]
        if not self.object_frame:
            return X.copy()
        out = X.copy()
        origin, rot = self._pose(X)
        robot = X[..., self._robot_s]
        if self.obj_kind == "pose2d":
            out[..., self._robot_s] = se2_to_frame(origin, rot, robot)
        else:
            out[..., self._robot_s] = to_frame(origin, rot, robot)
        return out

    def _turn(self, X, v, inverse: bool) -> np.ndarray:
        """Velocities of the robot part between the world and the object frame."""
        if not self.object_frame or self.obj_kind == "position":
            return v
        _, rot = self._pose(X)
        if self._robot_is_action and self.obj_kind == "pose2d":  # the whole action turns
            return rotate(-rot if inverse else rot, v)
        out = np.array(v, dtype=np.float64, copy=True)
        r = v[..., self._robot_u_s]
        if self.obj_kind == "pose2d":
            out[..., self._robot_u_s] = rotate(-rot if inverse else rot, r)
        else:
            out[..., self._robot_u_s] = (to_frame if inverse else from_frame)(0.0, rot, r)
        return out

    def demo_velocities(self, states: list, actions: list) -> list | None:
        """Per demo, its velocities from its actions (`velocities`); None where the
        actions give none (forces: `GPIPolicy.fit` then takes each demo's own steps)."""
        if self.tracking is not None:
            return None
        return [self.velocities(s, a) for s, a in zip(states, actions)]

    def velocities(self, X: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Dataset actions → the policy's velocities (in the frame); clipped to the
        action's bounds first (the env executed the clipped command). Forces give
        none (`demo_velocities`)."""
        if self.tracking is not None:
            raise ValueError("velocities: a force action gives no velocities; the demos' "
                             "own steps are (demo_velocities)")  # fmt: skip
        A = np.asarray(actions, np.float64)
        if self.low is not None or self.high is not None:
            A = np.clip(A, self.low, self.high)
        if A.shape[-1] != self.actuated.size:
            raise ValueError(f"action: {A.shape[-1]} coordinates, the declaration drives "
                             f"{self.actuated.size} ({list(self.spec.action.drives)})")  # fmt: skip
        u = A.copy()
        if self.spec.action.kind == "target":
            u[..., self.driven] = A[..., self.driven] - X[..., self.actuated[self.driven]]
        return self._turn(X, u, inverse=True)

    def env_action(self, X: np.ndarray, u: np.ndarray, runtime=None) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if self._composes_pulls:
            u = self._pose_pulls(runtime, u)
        u = np.asarray(u, np.float64)
        w = self._turn(X, u, inverse=False)
        if self.spec.action.kind == "target":
            if self._all_driven:
                w = X[..., self._driven_cols] + w
            else:
                if w is u:  # not turned: u is the runtime's
                    w = w.copy()
                at = self._driven_at
                w[..., at] = X[..., self._driven_cols] + w[..., at]
        if self.kinematic is not None:  # the chains' joints from their sites' motion (IK)
            cols = self.actuated[self.driven]
            w[:, self.driven] = self.kinematic.solve(X, cols, w[:, self.driven], runtime)
        if self.tracking is not None:  # forces that track the displacement (TrackingDecl)
            t = self.tracking
            w = t.kp * t.lookahead * w + t.kd * (w / t.dt - X[..., self.velocity])
        if self.low is not None and self.high is not None:
            return np.minimum(np.maximum(w, self.low), self.high)  # np.clip's values, faster
        if self.low is not None or self.high is not None:
            w = np.clip(w, self.low, self.high)
        return w

    # smoothing: in world velocities (the object frame turns with the object; the
    # features keep the object's pose as it is)
    def to_common(self, features: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._turn(features, u, inverse=False)

    def from_common(self, features: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._turn(features, u, inverse=True)

    @property
    def draws_world_points(self) -> bool:
        """A robot part of 2 or 3 coordinates: its points are drawn."""
        return 2 <= len(self._drawn_robot()) <= 3

    def _drawn_robot(self) -> np.ndarray:
        return self.robot if self.object_frame else self.actuated[self.driven]

    def world_point(self, X_row: np.ndarray, point: np.ndarray) -> np.ndarray | None:
        """A demo point's robot position in the env's coordinates (at state X_row)."""
        robot = self._drawn_robot()
        if not 2 <= len(robot) <= 3:
            return None
        p = np.asarray(point, np.float64)[robot]
        if self.standard is not None:
            p = p * self.standard[1][robot] + self.standard[0][robot]
        if not self.object_frame:
            return p
        origin, rot = self._pose(np.asarray(X_row, np.float64))
        return (
            se2_from_frame(origin, rot, p)
            if self.obj_kind == "pose2d"
            else from_frame(origin, rot, p)
        )

    def to_dict(self) -> dict:
        return {"task": self.spec.name, "frame": self.spec.frame.to_dict()}


# -- fit, save, load ---------------------------------------------------------------------
def _load_keys(path, format: str, spec: TaskSpec, key: str | None):
    """load_demos with the state key `key` (None: the reader's own) and the action key,
    trying each name's aliases (`spec.key_aliases`) where the file has another."""
    state_names = [None] if key is None else [key, *spec.key_aliases.get(key, ())]
    action_names = [spec.action.key, *spec.key_aliases.get(spec.action.key, ())]
    first = None
    for s in state_names:
        for a in action_names:
            try:
                return load_demos(path, format=format, state_keys=None if s is None else [s],
                                  action_key=a)  # fmt: skip
            except DataError as e:
                first = first or e
    raise first


def read_dataset(path, spec: TaskSpec, format: str = "auto", episodes=None):
    """Per episode: (arrays by key, actions) of the dataset at `path` (a key the file
    names otherwise read under one of its `key_aliases`)."""
    per_key, info = {}, None
    default = None
    for key in spec.state_keys:
        demos = None
        if default is None:  # the reader's own keys: some formats name what they read
            default = _load_keys(path, format, spec, None)
        if _reader_keys(default) in ([key], *([a] for a in spec.key_aliases.get(key, ()))):
            demos = default
        if demos is None:
            demos = _load_keys(path, format, spec, key)
        per_key[key] = [np.asarray(o, np.float64).reshape(len(o), -1) for o in demos.observations]
        if info is None:
            actions = [np.asarray(a, np.float64).reshape(len(a), -1) for a in demos.actions]
            info = {"format": demos.format, "n_episodes": demos.n_episodes, "names": {},
                    "n_steps": demos.n_steps, "fps": demos.info.get("fps")}  # fmt: skip
        names = (demos.info.get("feature_names") or {}).get(key)
        info["names"][key] = list(names) if names else None
    n = len(actions)
    if episodes is not None:
        bad = [i for i in episodes if not 0 <= int(i) < n]
        if bad:
            raise ValueError(f"episodes: {bad[:5]} not in 0..{n - 1}")
        keep = [int(i) for i in episodes]
    else:
        keep = list(range(n))
    eps = [({k: per_key[k][i] for k in per_key}, actions[i]) for i in keep]
    return eps, info


def _reader_keys(demos) -> list | None:
    keys = demos.info.get("state_keys") or demos.info.get("obs_keys")
    return list(keys) if keys else None


def _references(spec: TaskSpec, episodes) -> dict:
    out = {}
    for p in spec.state:
        if p.transform is not None or p.obs_transform is not None:
            values = None
            if p.transform is not None and episodes:
                arr = episodes[0][0][p.key]
                values = arr if p.index is None else arr[:, list(p.index)]
            out[p.name] = _reference(p, values)
    return out


def demo_arrays(spec: TaskSpec, episodes, references=None):
    """(raw states, actions) per episode from the dataset's arrays."""
    states = [read_state(spec, arrays, "data", references=references) for arrays, _ in episodes]
    return states, [a for _, a in episodes]


def fit_declared(
    data,
    spec: TaskSpec,
    *,
    format: str = "auto",
    episodes=None,
    extra_data=(),
) -> GPIController:
    """GPI fitted on dataset `data` as `spec` declares: the controller of one env
    (`GPIController.resize` for more). `episodes`: only these episode indices;
    `extra_data`: more datasets appended (`GPIPolicy.add`: the first fit's distance
    unit kept)."""
    eps, info = read_dataset(data, spec, format, episodes)
    return fit_episodes(eps, info, spec, data, format=format, episodes=episodes,
                        extra_data=extra_data)  # fmt: skip


def fit_episodes(eps, info: dict, spec: TaskSpec, data, *, format: str = "auto",
                 episodes=None, extra_data=()) -> GPIController:  # fmt: skip
    """`fit_declared` on episodes `read_dataset` has read already (those of `data`,
    `episodes` of them: the policy file records where its demos came from)."""
    info = dict(info)
    refs = _references(spec, eps)
    states, actions = demo_arrays(spec, eps, refs)
    cols = read_parts(spec, eps[0][0], "data", refs)
    widths = {p.name: c.shape[1] for p, c in zip(spec.state, cols)}
    layout = Layout.of(spec, widths)
    standard = None
    if spec.standardize:  # constant coordinates (a fixed target) carry none: unscaled
        all_states = np.concatenate(states)
        std = all_states.std(axis=0)
        standard = (all_states.mean(axis=0), np.where(std > 1e-6, std, 1.0))
    adapter = DeclaredAdapter(spec, layout, refs, standard=standard)
    names = _state_names(spec, info.pop("names"))
    policy = declared_policy(spec, layout, adapter, names).fit(
        [adapter.features(s) for s in states], adapter.demo_velocities(states, actions))
    n_extra = 0
    for extra in extra_data:
        more, _ = read_dataset(extra, spec, format)
        s_more, a_more = demo_arrays(spec, more, refs)
        policy.add([adapter.features(s) for s in s_more],
                   adapter.demo_velocities(s_more, a_more))  # fmt: skip
        n_extra += len(more)
    policy.metadata_ = {
        "kind": POLICY_KIND,
        "spec": spec.to_dict(),
        "widths": layout.widths(),
        "references": {k: v.tolist() for k, v in refs.items()},
        "standard": None if standard is None else [v.tolist() for v in standard],
        "source": {
            "data": str(data),
            **info,
            "episodes": None if episodes is None else [int(i) for i in episodes],
            "extra_data": [str(e) for e in extra_data],
            "n_extra_episodes": n_extra,
        },  # fmt: skip
    }
    adapter.prepare(policy)
    return GPIController(policy, adapter, spec.gpi.runtime)


def declared_policy(spec: TaskSpec, layout: Layout, adapter: DeclaredAdapter,
                    names: list | None = None) -> GPIPolicy:  # fmt: skip
    """The declaration's GPI policy, unfitted: its metric over the policy's states, the
    driven coordinates actuated, its parameters (`fit` it on `adapter.features` of the
    demos, or on curves given in the policy's states: a planner's path)."""
    gain = adapter.attraction_gain()
    return spec.gpi.policy(
        declared_metric(spec, layout, names),
        [None if c < 0 else int(c) for c in adapter.actuated],
        stop_at_end=spec.stop_at_end,
        **({} if gain is None else {"attraction_gain": gain}),
    )


def _state_names(spec: TaskSpec, names: dict) -> list[str] | None:
    """The raw state's feature names, where the dataset names every part's key."""
    out: list[str] = []
    for p in spec.state:
        n = names.get(p.key)
        if n is None or p.transform is not None:
            return None
        out += [n[i] for i in p.index] if p.index is not None else list(n)
    return out


def save_declared(path: str | os.PathLike, controller: GPIController) -> None:
    """One policy file: the fitted demos and the declaration (npz + JSON, no pickle)."""
    meta = getattr(controller.policy_, "metadata_", None) or {}
    if meta.get("kind") != POLICY_KIND:
        raise ValueError("save_declared: the controller was not fitted from a declaration")
    controller.policy_.save(path, metadata=meta)


def load_declared(path: str | os.PathLike) -> tuple[GPIPolicy, TaskSpec, DeclaredAdapter]:
    """(policy, declaration, adapter) of a declared task's policy file, every field
    checked."""
    policy = GPIPolicy.load(path)
    return (policy, *_declared_parts(policy, path))


def read_declaration(path: str | os.PathLike) -> TaskSpec:
    """The declaration a declared task's policy file carries, read without fitting its
    adapter (no kinematics, no hold phases): what `gpi eval env:` needs before its run."""
    return _declaration(read_policy_metadata(path), path)


def _declaration(meta: dict, path) -> TaskSpec:
    if meta.get("kind") != POLICY_KIND or "spec" not in meta:
        raise ValueError(f"{path}: not a policy file of a declared task (`gpi fit --data "
                         f"D [--spec S.toml]`); its metadata kind is "
                         f"{meta.get('kind')!r}")  # fmt: skip
    try:
        return TaskSpec.from_dict(meta["spec"])
    except (SpecError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: field 'spec': {e}") from None


def _declared_parts(policy: GPIPolicy, path) -> tuple[TaskSpec, DeclaredAdapter]:
    """The declaration and adapter a loaded policy carries (`path`: for the errors)."""
    meta = policy.metadata_
    spec = _declaration(meta, path)
    try:
        layout = Layout.of(spec, meta["widths"])
    except (SpecError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: field 'spec': {e}") from None
    if layout.policy_dim != policy.demos_.state_dim:
        raise ValueError(f"{path}: field 'widths': {layout.policy_dim} coordinates, the demos have "
                         f"{policy.demos_.state_dim}")  # fmt: skip
    refs = {k: np.asarray(v, np.float64) for k, v in (meta.get("references") or {}).items()}
    try:
        adapter = DeclaredAdapter(spec, layout, refs, standard=meta.get("standard"))
    except SpecError as e:
        raise ValueError(f"{path}: field 'standard': {e}") from None
    adapter.prepare(policy)
    act = [None if c < 0 else int(c) for c in adapter.actuated]
    fitted = [None if c < 0 else int(c) for c in policy.demos_.actuated]
    if act != fitted:
        raise ValueError(f"{path}: field 'spec': the declared action drives {act}, the "
                         f"fitted demos {fitted}")  # fmt: skip
    return spec, adapter


def load(path: str | os.PathLike, n_envs: int = 1) -> GPIController:
    """The GPI controller a policy file declares, for `n_envs` envs: `reset(seed=…)`,
    `act(obs)` (an array or a dict of arrays; one row per env), `explain(obs)`,
    `step_record(i)`. Files of `gpi fit --data` (with or without --spec) and of
    `gpi fit pusht` load; the file is read once."""
    policy = GPIPolicy.load(path)
    return controller_of(policy, path, n_envs)


def controller_of(policy: GPIPolicy, path, n_envs: int = 1) -> GPIController:
    """`load`'s controller from the file's policy, already loaded (`path`: for errors);
    a declared task's controller has its declaration as `adapter_.spec`."""
    task = task_of_policy_file(policy.metadata_)
    if task is not None:  # a task's own file (`gpi fit pusht`)
        return load_task_policy_file(task, policy, path, n_envs)
    spec, adapter = _declared_parts(policy, path)
    return GPIController(policy, adapter, spec.gpi.runtime, n_envs=n_envs)
