"""GPI on the Panda arm for Lift, Can and Square (robomimic low-dim state, delta OSC actions).

State x = [eef position (3), eef quaternion (4, xyzw), gripper fingers (2),
object-state (10 / 14 / 14)]: 19 / 23 / 23 dims. The paper's Table 2 lists
9 / 16 / 16 state dims without saying which coordinates they are; we do not
guess a definition.

Metric (`arm_metric`): the robot part is the eef position (m), the eef
orientation (quaternion geodesic, rad, times `rot_weight` m/rad) and the
fingers; the object part (role "env": it ranks demos, attraction never acts
on it) splits object-state into its positions (Euclidean) and quaternions
(geodesic; the object-to-eef quaternion by the geodesic, as a plain vector, or
left out: `ArmConfig.relative_quat`).

Action at x, over the K nearest demos with w = softmax(−β d):
    Σ_i w_i [λ1 · u_i(κ) + λ2 · a_i(x)],
u_i(κ) the demo's delta command at its nearest state κ (progression) and
a_i(x) the attraction toward κ's end-effector pose in the controller's units:
(p_κ − p) / 5 cm for position, log(q_κ q⁻¹) as axis-angle / 0.5 rad for
rotation; none on the gripper (a binary command: the demos' command is
followed). Clipped to the action bounds [−1, 1].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from gpi.baselines.knn import KNNPolicy
from gpi.control import ControllerBase, GPIController, GPIParams, TaskConfig
from gpi.declared import DeclaredAdapter, Layout, term_coords
from gpi.frames import quat_conjugate, quat_log_axis_angle, quat_multiply
from gpi.metrics import Euclidean, Quaternion, StateMetric, Term
from gpi.spec import FrameDecl, TaskSpec, shipped_declaration
from gpi.tasks.robomimic.env import OBS_KEYS, POS_SCALE, check_task

__all__ = [
    "ArmAdapter",
    "arm_config_of_declaration",
    "arm_declaration",
    "ArmConfig",
    "ARM_PRESETS",
    "OBJECT_TERMS",
    "arm_metric",
    "ArmGPI",
    "ArmKNN",
    "quat_log_axis_angle",
    "fill_relative_quat",
]

# robosuite 1.5's object-state, part by part (name, start, stop); quaternions are xyzw
OBJECT_TERMS = {
    "lift": [("cube_pos", 0, 3, "pos"), ("cube_quat", 3, 7, "quat"),
             ("gripper_to_cube", 7, 10, "pos")],
    "can": [("can_to_eef_pos", 0, 3, "pos"), ("can_to_eef_quat", 3, 7, "relquat"),
            ("can_pos", 7, 10, "pos"), ("can_quat", 10, 14, "quat")],
    "square": [("nut_to_eef_pos", 0, 3, "pos"), ("nut_to_eef_quat", 3, 7, "relquat"),
               ("nut_pos", 7, 10, "pos"), ("nut_quat", 10, 14, "quat")],
}  # fmt: skip
# "relquat": robosuite reports the object-to-eef quaternion as zeros on an episode's
# first observation (not a rotation) and with either sign (q ≡ −q); see
# `ArmConfig.relative_quat` for how it is compared
ROBOT_DIM = 9  # eef position 3, eef quaternion 4, fingers 2
ATTRACTION_FRAMES = ("world", "object", "object_pose")
GRIPPER_MODES = ("blend", "binary")
RELATIVE_QUAT_MODES = ("chord", "geodesic", "off")
# the object's world position within object-state
OBJECT_POS = {"lift": slice(0, 3), "can": slice(7, 10), "square": slice(7, 10)}
# the task's grasp test from the state (robosuite's own reads contacts, which the state
# lacks): the object's position within this distance of the eef. Can's scripted demos
# close with the can 0.7 cm (median), at most 1.8 cm, from the eef; Square's nut is
# held by its handle, about 5.4 cm from the nut's centre (not yet checked on its demos)
GRASP_RADIUS = {"lift": 0.03, "can": 0.03, "square": 0.1}


def _arm_gpi() -> GPIParams:
    return GPIParams(k=3, beta=1.0, lambda1=1.0, lambda2=0.1, projection="sample")


@dataclass(frozen=True)
class ArmConfig(TaskConfig):
    """GPI's parameters on the arm (distances in metres; rotations weighted into metres).

    `gpi`: GPI's own parameters (β in 1 / the median step between consecutive demo
    states; `stationary_tol`: where a demo stood still, blocked on the can or
    waiting to close, the command of the stretch's last state, in demo steps; the
    runtime's `suppress_steps`: the paper's suppression, appendix C, so a κ
    stalled against contact must move on; 0: off, a pure policy)."""

    rot_weight: float = 0.05  # metres per radian of eef rotation
    grip_weight: float = 1.0
    object_weight: float = 1.0
    object_rot_weight: float = 0.05  # metres per radian of object rotation
    # where the position attraction anchors κ's pose: "world" (κ's eef position), or
    # "object" (κ's eef position relative to κ's object, placed at this object, while
    # κ's gripper is open; κ's object position while κ holds it: see `ArmGPI`), or
    # "object_pose" (the object's rotation too: κ's eef pose relative to κ's object's
    # pose, turned onto this object's; holding, the turn to κ's object's orientation)
    attraction_frame: str = "world"
    # the gripper command: "blend" — the weighted mean of the neighbours' (a fraction
    # half-closes the fingers); "binary" — its sign, as every demo command is ±1
    gripper: str = "blend"
    # the object-to-eef quaternion: "chord" — compared as a plain vector (the Euclidean
    # chord, ×2: about the angle for small rotations); "geodesic" — by the rotation
    # geodesic, blind to the sign; "off" — left out. robosuite reports it with either
    # sign (q ≡ −q: 7% of Can's and 14% of Square's demo steps flip), so the chord
    # jumps by ~11 demo steps at a flip. For the geodesic, the zeros of an episode's
    # first observation are replaced by the rotation they stand for
    # (`fill_relative_quat`). The relative orientation is a function of the eef's and
    # the object's, both in the metric; the term weighs it
    relative_quat: str = "chord"
    gpi: GPIParams = field(default_factory=_arm_gpi)

    def __post_init__(self):
        if self.gripper not in GRIPPER_MODES:
            raise ValueError(f"gripper: expected one of {GRIPPER_MODES}, got {self.gripper!r}")
        if self.relative_quat not in RELATIVE_QUAT_MODES:
            raise ValueError(
                f"relative_quat: expected one of {RELATIVE_QUAT_MODES}, got {self.relative_quat!r}"
            )
        if self.attraction_frame not in ATTRACTION_FRAMES:
            raise ValueError(
                f"attraction_frame: expected one of {ATTRACTION_FRAMES}, got "
                f"{self.attraction_frame!r}"
            )


# Per-task settings chosen on the robomimic `tune` seeds, every run kept in
# docs/sweeps/robomimic_<task>_tune.md. Lift (first 50 tune seeds): every setting 100%,
# the defaults stay. Can (first 30): the object frame 93% against 80% for the world
# frame; λ2 = 0: 67%; the binary gripper tied at 93%; stationary_tol 0.5 / 1: 87 / 90%;
# the object-to-eef quaternion left out: 100%. That saturates the first 30, so
# stationary_tol was tried again with it on the other 70 tune seeds
# (docs/sweeps/robomimic_can_tune_rest.md): 0.2 gave 96% (67 of 70) against 94% (66):
# one episode, kept by the sweep's rule (the higher score). Square
# (first 30): the object frame 90% against 77%, then K = 1 93%; no later axis beat it
# (λ2 0 / 0.3: 70 / 83%, suppression 87%, rotation weight 0.2 90%, binary gripper tied).


def arm_metric(task: str, cfg: ArmConfig):
    """The StateMetric over [eef pos, eef quat, fingers, object-state] of `task`."""
    check_task(task)
    terms = [
        Term("eef_pos", (0, 1, 2), Euclidean()),
        Term("eef_quat", (3, 4, 5, 6), Quaternion(), weight=cfg.rot_weight),
        Term("gripper", (7, 8), Euclidean(), weight=cfg.grip_weight),
    ]
    for name, a, b, kind in OBJECT_TERMS[task]:
        coords = tuple(range(ROBOT_DIM + a, ROBOT_DIM + b))
        w = cfg.object_weight * (cfg.object_rot_weight if "quat" in kind else 1.0)
        if kind == "quat":
            terms.append(Term(name, coords, Quaternion(), weight=w, role="env"))
        elif kind == "relquat":
            if cfg.relative_quat == "off":
                continue
            if cfg.relative_quat == "geodesic":
                terms.append(Term(name, coords, Quaternion(), weight=w, role="env"))
            else:
                terms.append(Term(name, coords, Euclidean(), weight=2.0 * w, role="env"))
        else:
            terms.append(Term(name, coords, Euclidean(), weight=w, role="env"))
    return StateMetric(terms, ROBOT_DIM + OBJECT_TERMS[task][-1][2])


def fill_relative_quat(task: str, X: np.ndarray) -> np.ndarray:
    """X (..., n) with robosuite's all-zero object-to-eef quaternion (an episode's first
    observation) replaced by the rotation it stands for, q_eef⁻¹ ⊗ q_object (the
    object's orientation in the eef frame: what robosuite reports on every later step,
    up to sign). The geodesic needs unit quaternions; other rows are returned as is."""
    X = np.asarray(X, np.float64)
    rel = [a for _, a, _, kind in OBJECT_TERMS[task] if kind == "relquat"]
    if not rel:
        return X
    r = slice(ROBOT_DIM + rel[0], ROBOT_DIM + rel[0] + 4)
    zero = np.linalg.norm(X[..., r], axis=-1) < 1e-9
    if not zero.any():
        return X
    obj = [a for _, a, _, kind in OBJECT_TERMS[task] if kind == "quat"][0] + ROBOT_DIM
    X = X.copy()
    X[zero, r] = quat_multiply(quat_conjugate(X[zero][:, 3:7]), X[zero][:, obj : obj + 4])
    return X


def _demo_arrays(demos, task: str, cfg: ArmConfig) -> tuple[list[np.ndarray], list[np.ndarray]]:
    if list(demos.info.get("obs_keys", OBS_KEYS)) != list(OBS_KEYS):
        raise ValueError(f"demos: observation keys {demos.info.get('obs_keys')}, need {OBS_KEYS}")
    states = demos.observations
    if cfg.relative_quat == "geodesic":
        states = [fill_relative_quat(task, x) for x in states]
    # the env clips commands to [−1, 1]: the clipped command is what it executed
    return states, [np.clip(a, -1.0, 1.0) for a in demos.actions]


def _query_states(task: str, cfg: ArmConfig, x: np.ndarray) -> np.ndarray:
    """(B, n) float64 states as the policy compares them (see `fill_relative_quat`)."""
    X = np.asarray(x, np.float64)
    X = X if X.ndim == 2 else X[None]
    return fill_relative_quat(task, X) if cfg.relative_quat == "geodesic" else X


# each task's object part in its declaration (<task>.toml): the object frame's object
_OBJECT_PART = {"lift": "cube", "can": "can", "square": "nut"}


def _shipped_declaration(task: str) -> TaskSpec:
    return shipped_declaration("gpi.tasks.robomimic", f"{task}.toml")


def arm_config_of_declaration(task: str, spec: TaskSpec) -> ArmConfig:
    """The arm config a task's declaration says (`<task>.toml`): each metric term read
    by the state coordinates it compares (`arm_metric`'s terms: the eef position and
    rotation, the fingers, the object-state's parts), its attraction frame and GPI's
    parameters. The object-to-eef quaternion compared as a vector is "chord" (its
    weight twice the object's rotation weight), left out "off"."""
    check_task(task)
    layout = Layout.indexed(spec)
    by_coords: dict[tuple, tuple] = {}  # coords → (metric, weight)
    for t in spec.metric:
        idx = term_coords(spec.part(t.part), t.coords, layout.idx(t.part))
        by_coords[tuple(idx)] = (t.metric, t.weight)

    def weight(coords, metric: str) -> float | None:
        got = by_coords.pop(tuple(coords), None)
        if got is not None and got[0] != metric:
            raise ValueError(f"{spec.name}: the term on coordinates {list(coords)} is "
                             f"{got[0]}; `arm_metric` compares them by {metric}")  # fmt: skip
        return None if got is None else got[1]

    if weight((0, 1, 2), "euclidean") != 1.0:
        raise ValueError(f"{spec.name}: the eef position's term weighs 1 (metres)")
    fields = {"rot_weight": weight((3, 4, 5, 6), "quaternion"),
              "grip_weight": weight((7, 8), "euclidean")}  # fmt: skip
    pos, rot, rel = set(), set(), None
    for _, a, b, kind in OBJECT_TERMS[task]:
        coords = tuple(range(ROBOT_DIM + a, ROBOT_DIM + b))
        if kind == "pos":
            pos.add(weight(coords, "euclidean"))
        elif kind == "quat":
            rot.add(weight(coords, "quaternion"))
        else:
            rel = weight(coords, "euclidean")
    if len(pos) != 1 or len(rot) != 1 or None in pos | rot or by_coords or None in fields.values():
        raise ValueError(f"{spec.name}: not {task}'s terms (`arm_metric`): left "
                         f"{sorted(by_coords)}, object weights {pos} and {rot}")  # fmt: skip
    (w,), (wr,) = pos, rot
    if rel is not None and rel != 2.0 * wr:
        raise ValueError(f"{spec.name}: the object-to-eef quaternion compared as a vector "
                         f"weighs twice the object's rotation ({2.0 * wr}), got {rel}")  # fmt: skip
    frame = ("world" if spec.frame.kind == "world"
             else "object_pose" if spec.frame.rotation else "object")  # fmt: skip
    has_rel = any(kind == "relquat" for *_, kind in OBJECT_TERMS[task])
    relative = "off" if has_rel and rel is None else "chord"  # lift has none: the default
    return ArmConfig(**fields, object_weight=w, object_rot_weight=wr / w,
                     attraction_frame=frame, relative_quat=relative, gpi=spec.gpi)  # fmt: skip


def arm_declaration(task: str, config: ArmConfig) -> TaskSpec:
    """The task's declaration (`<task>.toml`) with `config`'s attraction frame and GPI
    parameters: the eef pose driven by delta-pose actions (rotation pulled toward each
    κ's orientation), and in the "object" frame the pull in a translation frame at
    the object, onto its carried position once held."""
    check_task(task)
    if config.attraction_frame == "world":
        frame = FrameDecl(kind="world")
    else:
        frame = FrameDecl(kind="object", object=_OBJECT_PART[task], robot="eef",
                          rotation=config.attraction_frame == "object_pose",
                          distance=False, grasp_action=6,
                          grasp_radius=GRASP_RADIUS[task])  # fmt: skip
    return dataclasses.replace(_shipped_declaration(task), frame=frame, gpi=config.gpi)


# Per-task settings (chosen as said above), as each task's declaration holds them
ARM_PRESETS: dict[str, ArmConfig] = {
    t: arm_config_of_declaration(t, _shipped_declaration(t)) for t in ("lift", "can", "square")
}


class ArmAdapter(DeclaredAdapter):
    """The arm's part of GPI's controller: the task's declaration (`arm_declaration`)
    acting, with what it does not declare: states as the policy compares them
    (`_query_states`: the geodesic relative quaternion), and the binary gripper.
    Out, the runtime's action plus the pulls composed from the same neighbours (the
    runtime's last query): rotation toward each κ's eef orientation, and in the
    "object" frame the position pull (`ArmGPI`); clipped to [−1, 1]."""

    curve_coords = (0, 1, 2)  # recordings draw the demos' eef paths

    def __init__(self, task: str, config: ArmConfig):
        spec = arm_declaration(task, config)
        super().__init__(spec, Layout.indexed(spec))
        self.task, self.config = task, config
        self.needs_query = True

    def features(self, obs: np.ndarray) -> np.ndarray:
        return _query_states(self.task, self.config, obs)

    def env_action(self, obs: np.ndarray, u: np.ndarray, runtime) -> np.ndarray:
        return self.compose(runtime.policy, runtime.last_input, u, runtime.last_query)

    def compose(self, policy, X: np.ndarray, u: np.ndarray, q) -> np.ndarray:
        """The env action at queries X (B, n) from the policy's u and its query q."""
        action = self.compose_pulls(X, u, q, policy.demos_)
        if self.config.gripper == "binary":
            action[:, 6] = np.where(action[:, 6] > 0.0, 1.0, -1.0)
        return np.clip(action, -1.0, 1.0)

    def to_dict(self) -> dict:
        return {"robomimic_task": self.task}


class ArmGPI(GPIController):
    """GPI for one robomimic task: `fit(DemoSet)` (from `read_robomimic`), `act(x)`
    (GPI's controller with `ArmAdapter`).

    Position attraction, per neighbour κ with eef position p_κ and object position
    o_κ, at the state's p and o (in metres, then / 5 cm):
    - frame "world": p_κ − p, the pull onto the curve in the eef coordinates;
    - frame "object": with h = 1 where κ holds the object (`gpi.frames.hold_phases`:
      from the step its command closes with the object within `GRASP_RADIUS`, until
      it opens; 0 before), (1 − h)·[(p_κ − o_κ) − (p − o)] + h·(o_κ − o): before the
      grasp the arm
      moves what it actuates relative to the object (the eef in the object's
      frame); holding it, moving the eef moves the object, so the pull is on
      the object's position (where κ carried it: the bin, the peg).
    """

    def __init__(self, task: str, config: ArmConfig | None = None):
        super().__init__()
        check_task(task)
        self.task = task
        self.config = config or ARM_PRESETS[task]

    def fit(self, demos) -> ArmGPI:
        cfg = self.config
        states, actions = _demo_arrays(demos, self.task, cfg)
        if actions[0].shape[1] != 7:
            raise ValueError(f"demos: {actions[0].shape[1]}-D actions, the arm takes 7")
        policy = cfg.gpi.policy(
            arm_metric(self.task, cfg),
            # position commands drive the eef position; rotation is pulled by the
            # adapter (a quaternion pull is not a per-coordinate gain); the gripper
            # follows the demos
            [0, 1, 2, None, None, None, None],
            # "object": the position pull is composed by the adapter, from the same
            # neighbours
            attraction_gain=[1.0 / POS_SCALE if cfg.attraction_frame == "world" else 0.0] * 3
            + [0.0] * 4,
        ).fit(states, actions)
        self.n_demos_ = len(states)
        adapter = ArmAdapter(self.task, cfg)
        adapter.prepare(policy)  # the hold phases of the object frame
        self.bind(policy, adapter, cfg.gpi.runtime)
        return self

    def explain(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """What `act(x)` composes at a fresh query: demos, time indices, distances,
        weights, the flows, the rotation attraction and the action."""
        X = self.adapter_.features(np.asarray(x, np.float64)[None])
        q = self.policy_.query(X)
        out = {name: getattr(q, name)[0] for name in q.__dataclass_fields__}
        pulls = self.adapter_.neighbour_pulls(X, q, self.policy_.demos_)
        out["rotation_attraction"] = pulls[0][1] * pulls[0][2][0]  # (K, 3), the eef's
        out["action"] = self.adapter_.compose(self.policy_, X, q.action, q)[0]
        return out

    def to_dict(self) -> dict:
        return {"name": "gpi", "robomimic_task": self.task, **self.config.to_dict()}


class ArmKNN(ControllerBase):
    """The ablation: kNN over all demo states pooled, same metric, k and β (VINN-like)."""

    def __init__(self, task: str, config: ArmConfig | None = None):
        super().__init__()
        check_task(task)
        self.task = task
        self.config = config or ARM_PRESETS[task]

    def fit(self, demos) -> ArmKNN:
        cfg = self.config
        states, actions = _demo_arrays(demos, self.task, cfg)
        self.policy_ = KNNPolicy(k=cfg.gpi.k, beta=cfg.gpi.beta, metric=arm_metric(self.task, cfg))
        self.policy_.fit(states, actions)
        self.n_demos_ = len(states)
        return self

    def act(self, x: np.ndarray) -> np.ndarray:
        X = _query_states(self.task, self.config, x)
        a = np.clip(self.policy_.act_batch(X), -1.0, 1.0)
        return a if np.ndim(x) == 2 else a[0]

    @property
    def nbytes(self) -> int:
        return int(self.policy_.nbytes)

    def to_dict(self) -> dict:
        cfg = self.config
        return {"name": "knn", "robomimic_task": self.task, "k": cfg.gpi.k, "beta": cfg.gpi.beta,
                "relative_quat": cfg.relative_quat}  # fmt: skip


def with_overrides(task: str, overrides: dict | None) -> ArmConfig:
    """The task's preset with the given fields changed."""
    return ARM_PRESETS[task].replace(**(overrides or {}))
