"""Controllers: what the episode loop steps, and the one GPI controller every task uses.

A controller starts episodes for some of its envs (`reset`, seeded, so the
same seed gives the same episode whatever the batching) and maps a batch of
observations, one row per env, to env actions (`act`). `Controller` declares
every member the episode loop (`gpi.eval.episodes`) and the harness read;
`ControllerBase` gives the defaults a controller without them needs (all envs
query every step, no explanation, no extra per-episode fields or timings).

`GPIController` is GPI on any task: a task *adapter* (observations → the
policy's states; the runtime's output → env actions), a fitted `GPIPolicy`,
and the runtime's execution options (`GPIRuntime`). The task wrappers
(PushT, Adroit, robomimic, ALOHA, the maze follower) are GPIControllers whose
only task-specific part is their adapter and how they fit it. `GPIParams` is
the one set of GPI's parameters every task config nests.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from gpi.policy import GPIPolicy, NotFittedError
from gpi.runtime import GPIRuntime, RuntimeOptions

__all__ = [
    "Controller",
    "ControllerBase",
    "Adapter",
    "GPIController",
    "GPIParams",
    "TaskConfig",
    "ObservationWrapper",
]


@runtime_checkable
class Controller(Protocol):
    """What the episode loop and the harness use of a controller, all of it."""

    queried: np.ndarray
    """(B,) bool: which envs ran a policy query in the last `act` (others replayed
    a planned chunk); latency counts calls where one did."""

    def reset(self, seed=None, env_ids=None) -> None:
        """Start new episodes for all envs, or for `env_ids`; `seed`: None, an int,
        or one int per reset env (the policy's own random stream)."""

    def begin(self, env_id: int, obs) -> None:
        """Env `env_id`'s first observation of an episode, before its first `act`
        (untimed: the maze plans its suffix here)."""

    def act(self, obs) -> np.ndarray:
        """Env actions (B, m) for observations (B, …) of the B envs."""

    def explain_last(self, env_id: int) -> dict | None:
        """The last query's answer for env `env_id` (demos, κ, the nearest point, and
        `world_point`: the top demo's point in the env's coordinates), or None."""

    def record_steps(self, on: bool) -> None:
        """Keep (or stop keeping) what each step computed, for `step_record`."""

    def step_record(self, env_id: int) -> dict | None:
        """What the last `act` computed for env `env_id` (`gpi.runtime.StepRecord`'s
        row, and the composed demos as curves), or None (not recording; no policy
        record: a baseline)."""

    def episode_info(self, env_id: int) -> dict:
        """Fields the controller adds to env `env_id`'s episode record (keys starting
        with "_" are artifacts, not results)."""

    def timings(self) -> dict[str, list[float]]:
        """Timing lists beside the call latency (e.g. the maze's plan_ms), drained."""

    @property
    def nbytes(self) -> int:
        """Bytes the policy holds (demos, tables, weights)."""

    def to_dict(self) -> dict:
        """Its full configuration, as the results record it."""


class ControllerBase:
    """Defaults for the optional parts of `Controller`."""

    def __init__(self, n_envs: int = 1):
        self.queried = np.ones(n_envs, dtype=bool)

    def reset(self, seed=None, env_ids=None) -> None:
        """Nothing to forget."""

    def begin(self, env_id: int, obs) -> None:
        """Nothing to prepare."""

    def explain_last(self, env_id: int) -> dict | None:
        return None

    def record_steps(self, on: bool) -> None:
        pass

    def step_record(self, env_id: int) -> dict | None:
        return None

    def episode_info(self, env_id: int) -> dict:
        return {}

    def timings(self) -> dict[str, list[float]]:
        return {}

    @property
    def nbytes(self) -> int:
        return 0

    def to_dict(self) -> dict:
        return {"name": type(self).__name__}


class Adapter:
    """The task-specific part of a GPI controller; the defaults are the identity.

    `observe(obs)`: what the env gives (an array, or a dict of arrays by key) → a
    batch of env states; `features(obs)`: env states (B, …) → the policy's states (B, n);
    `env_action(obs, u, runtime)`: the runtime's output u (B, m) → env actions;
    `world_point(obs_row, point)`: a demo point (n,) → the env coordinates drawn
    on videos (None: not drawn). `curves(obs_row, policy, rows)`: demo states
    (flat indices `rows`) as curves in the task's own coordinates, one (L, 2|3)
    array per view, for recordings (default: "world" through `world_point`, and
    "state" the `curve_coords` of the states, the actuated coordinates when there
    are two or three of them; no view: none drawn). `needs_query`: `env_action` reads the
    runtime's `last_query` (the runtime then always runs the full query, never
    the act-only path). An adapter whose states live in a moving frame may
    define `to_common` / `from_common` for smoothing (see `GPIRuntime`).
    """

    needs_query = False
    curve_coords: tuple | None = None  # state coordinates drawn as curves (see the doc)

    def observe(self, obs) -> tuple[np.ndarray, bool]:
        """Env observations → (a batch of env states (B, …) as `features` and
        `env_action` read them, whether `obs` was one observation unbatched)."""
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        return (obs[None] if single else obs), single

    def features(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float64)

    @property
    def draws_world_points(self) -> bool:
        """Whether `world_point` gives points (videos draw them; the runtime then keeps
        each query's neighbours)."""
        return type(self).world_point is not Adapter.world_point

    def curves(self, obs_row: np.ndarray, policy: GPIPolicy, rows: np.ndarray) -> dict:
        states = np.asarray(policy.demos_.states[rows], np.float64)
        out = {}
        if self.draws_world_points:
            out["world"] = np.stack([self.world_point(obs_row, x) for x in states])
        coords = self.curve_coords
        if coords is None:
            act = policy.demos_.actuated
            coords = tuple(int(c) for c in act[act >= 0])
        if 2 <= len(coords) <= 3:
            out["state"] = states[:, list(coords)]
        return out

    def env_action(self, obs: np.ndarray, u: np.ndarray, runtime: GPIRuntime) -> np.ndarray:
        return u

    def world_point(self, obs_row: np.ndarray, point: np.ndarray) -> np.ndarray | None:
        return None

    def to_dict(self) -> dict:
        return {}


class GPIController(ControllerBase):
    """GPI on one task: adapter + fitted policy + runtime, for `n_envs` envs.

    ``act(obs)``: X = adapter.features(obs); u = runtime.step(X) (the policy, under
    the execution options); the env action is adapter.env_action(obs, u,
    runtime). One observation (width,) gives one action.
    """

    def __init__(
        self,
        policy: GPIPolicy | None = None,
        adapter: Adapter | None = None,
        options: RuntimeOptions | None = None,
        n_envs: int = 1,
    ):
        super().__init__(n_envs)
        self.n_envs = n_envs
        self.runtime: GPIRuntime | None = None
        if policy is not None:
            self.bind(policy, adapter or Adapter(), options)

    def bind(self, policy: GPIPolicy, adapter: Adapter, options: RuntimeOptions | None) -> None:
        """Use `policy` through `adapter` under `options` (starts every env afresh; a
        recording stays on)."""
        recording = self.runtime is not None and self.runtime.record
        self.policy_, self.adapter_ = policy, adapter
        smooth_frame = adapter if hasattr(adapter, "to_common") else None
        self.runtime = GPIRuntime(
            policy,
            options,
            n_envs=self.n_envs,
            action_frame=smooth_frame,
            keep_query=adapter.needs_query or adapter.draws_world_points,
            any_batch=True,  # a batch of states, where the options keep nothing per env
            record=recording,
        )
        self._last_obs = None

    def _runtime(self) -> GPIRuntime:
        if self.runtime is None:
            raise NotFittedError(f"{type(self).__name__}: call fit first")
        return self.runtime

    def reset(self, seed=None, env_ids=None) -> None:
        """New episodes for all envs or for `env_ids` (see `GPIRuntime.reset`); one int
        seed per reset env, or one int for all."""
        rt = self._runtime()
        if seed is not None and np.ndim(seed) and env_ids is None and rt.n_envs == 1:
            seed = int(np.atleast_1d(seed)[0])
        rt.reset(seed=seed, env_ids=env_ids)

    def act(self, obs) -> np.ndarray:
        rt = self._runtime()
        batch, single = self.adapter_.observe(obs)
        u = rt.step(self.adapter_.features(batch))
        self.queried = rt.queried
        self._last_obs = batch
        a = self.adapter_.env_action(batch, u, rt)
        return a[0] if single else a

    def explain(self, obs) -> dict[str, np.ndarray]:
        """What a fresh query at one observation composes (`GPIPolicy.explain` on its
        state: demos, time indices, distances, weights, flows)."""
        self._runtime()
        batch, single = self.adapter_.observe(obs)
        if not single:
            raise ValueError(f"explain: one observation, got a batch of {len(batch)}")
        return self.policy_.explain(self.adapter_.features(batch)[0])

    def resize(self, n_envs: int) -> None:
        """Act for `n_envs` envs from now on (every env starts afresh; `reset` them)."""
        if int(n_envs) < 1:
            raise ValueError(f"n_envs: expected >= 1, got {n_envs}")
        rt = self._runtime()
        self.n_envs = int(n_envs)
        self.queried = np.ones(self.n_envs, dtype=bool)
        self.bind(self.policy_, self.adapter_, rt.options)

    def explain_last(self, env_id: int) -> dict | None:
        rt = self.runtime
        q = None if rt is None else rt.last_query
        if q is None:
            return None
        rows = np.flatnonzero(rt.last_envs == env_id)
        if rows.size == 0:
            return None
        r = rows[0]
        out = {"demo": q.demo[r], "index": q.index[r], "distance": q.distance[r],
               "weight": q.weight[r], "point": q.point[r]}  # fmt: skip
        out["world_point"] = self.adapter_.world_point(self._last_obs[env_id], q.point[r, 0])
        return out

    def record_steps(self, on: bool) -> None:
        self._runtime().record = bool(on)

    def episode_info(self, env_id: int) -> dict:
        """The runtime's counts of the episode (`GPIRuntime.episode_counts`: dominant-demo
        switches, stalls broken)."""
        rt = self.runtime
        return {} if rt is None else rt.episode_counts(env_id)

    def step_record(self, env_id: int) -> dict | None:
        """The runtime's record of env `env_id`'s last step (`StepRecord.row`: the query
        it ran, excluded states, demo, κ, distance, weight, both flows, the action in
        the policy's frame), with "curves": per composed demo, its whole path in the
        task's views (`Adapter.curves`; {} for an empty slot)."""
        rt = self.runtime
        rec = None if rt is None else rt.last_record
        if rec is None or not 0 <= env_id < rec.t.size:
            return None
        out = rec.row(env_id)
        d, obs = self.policy_.demos_, self._last_obs[env_id]
        out["curves"] = [
            {}
            if e < 0
            else self.adapter_.curves(obs, self.policy_, np.arange(d.starts[e], d.ends[e]))
            for e in out["demo"].tolist()
        ]
        return out

    def demo_path(self, env_id: int, before: int = 10, after: int = 30) -> dict | None:
        """The demo that weighed most in env `env_id`'s last query, around κ: its states
        from κ − `before` to κ + `after` mapped to the env's coordinates by the adapter
        (`world_point`, at the current observation), with the demo, κ and its weight;
        None where there was no query or the adapter draws nothing (videos)."""
        last = self.explain_last(env_id)
        if last is None or last.get("world_point") is None:
            return None
        top = int(np.argmax(last["weight"]))
        demo, kappa = int(last["demo"][top]), float(last["index"][top])
        d = self.policy_.demos_
        start, end = int(d.starts[demo]), int(d.ends[demo])
        at = start + int(round(kappa))
        rows = np.arange(max(start, at - before), min(end, at + after + 1))
        obs = self._last_obs[env_id]
        points = [self.adapter_.world_point(obs, d.states[j].astype(np.float64)) for j in rows]
        return {"demo": demo, "index": kappa, "weight": float(last["weight"][top]),
                "path": np.asarray(points, np.float64)}  # fmt: skip

    @property
    def nbytes(self) -> int:
        return int(self._runtime().policy.nbytes)

    def to_dict(self) -> dict:
        return {"name": "gpi", **self.adapter_.to_dict(), "params": self.policy_.get_config()}


# -- GPI's parameters, once --------------------------------------------------------------
@dataclass(frozen=True)
class GPIParams:
    """GPI's own parameters, the same for every task (a task config nests one).

    k: the nearest demos composed; beta: softmax sharpness over their distances
    (in 1 / the distance unit); weighting: "softmax" (the paper's text) or
    "inverse-distance" (the authors' code; β unused); lambda1 / lambda2: progression and attraction
    gains; projection: "curve" (the nearest point on the demo's polyline) or
    "sample" (its nearest state); backend: the nearest-demo search (same
    actions, other speed); stationary_tol: the command of a stretch where a demo
    stood still (`GPIPolicy`; 0: off); runtime: the execution options
    (`RuntimeOptions`: horizon, noise, subsampling, smoothing, suppression,
    commitment, stall escape); composition: "average" (the paper's) or "mode" (the
    heaviest group of demos whose progressions agree, cosine >= mode_agreement);
    lambda2_rotation: the attraction gain on a driven pose's rotation, the pull
    toward κ's orientation that the adapter composes (None: lambda2). A controller
    that tracks small rotation commands slowly (robosuite's OSC) is pulled onto the
    demos' orientation by the one λ2 much more slowly than onto their position.
    """

    k: int = 3
    beta: float = 1.0
    weighting: str = "softmax"
    composition: str = "average"
    mode_agreement: float = 0.5
    lambda1: float = 1.0
    lambda2: float = 0.5
    projection: str = "curve"
    backend: str = "auto"
    stationary_tol: float = 0.0
    lambda2_rotation: float | None = None
    runtime: RuntimeOptions = field(default_factory=RuntimeOptions)

    def __post_init__(self):
        r = self.lambda2_rotation
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float))
                              or not np.isfinite(r) or r < 0):  # fmt: skip
            raise ValueError(f"lambda2_rotation: expected a number >= 0 or None, got {r!r}")

    @property
    def rotation_gain(self) -> float:
        """The attraction gain on rotations: lambda2_rotation, or λ2 where unset."""
        return self.lambda2 if self.lambda2_rotation is None else float(self.lambda2_rotation)

    def policy(self, metric, actuated, **fixed) -> GPIPolicy:
        """The unfitted `GPIPolicy` of these parameters over `metric`; `fixed`: what
        the task decides (attraction gains, stop_at_end, …)."""
        return GPIPolicy(
            k=self.k,
            beta=self.beta,
            weighting=self.weighting,
            composition=self.composition,
            mode_agreement=self.mode_agreement,
            lambda1=self.lambda1,
            lambda2=self.lambda2,
            metric=metric,
            actuated=actuated,
            projection=self.projection,
            backend=self.backend,
            stationary_tol=self.stationary_tol,
            **fixed,
        )

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "runtime"}
        d["runtime"] = self.runtime.to_dict()
        return d

    def replace(self, **changes) -> GPIParams:
        """A copy with fields changed; runtime fields may be given flat or as a dict."""
        rt_names = {f.name for f in fields(RuntimeOptions)}
        rt = {k: changes.pop(k) for k in list(changes) if k in rt_names}
        if isinstance(changes.get("runtime"), dict):
            rt = {**changes.pop("runtime"), **rt}
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"gpi params: unknown keys {sorted(unknown)}")
        out = replace(self, **changes)
        if rt:
            out = replace(out, runtime=RuntimeOptions(**{**asdict(out.runtime), **rt}))
        return out


GPI_NAMES = frozenset(f.name for f in fields(GPIParams)) | frozenset(
    f.name for f in fields(RuntimeOptions)
)
# what a fitted policy changes without a refit (`GPIPolicy.set_params` takes effect at
# the next call; the runtime's options are the controller's): a saved policy takes
# these from the command line; the rest (metric and its weights, frame, projection,
# backend, stationary runs, the demos) are fixed by the fit
POLICY_REFIT_FREE = ("k", "beta", "lambda1", "lambda2", "weighting", "composition",
                     "mode_agreement", "stop_at_end")  # its own (fmt: skip)
REFIT_FREE = frozenset(POLICY_REFIT_FREE) | frozenset(f.name for f in fields(RuntimeOptions))


class TaskConfig:
    """A task config's shared part: a dataclass with a nested `gpi: GPIParams`.

    `replace(**changes)` takes GPI's and the runtime's fields flat (k=1,
    horizon=8) or nested (gpi={...}); `from_dict` reads `to_dict`'s output (and
    the flat form older files wrote); `to_dict` nests GPI's parameters under
    "gpi".
    """

    gpi: GPIParams

    def replace(self, **changes) -> Any:
        flat = {k: changes.pop(k) for k in list(changes) if k in GPI_NAMES}
        nested = changes.pop("gpi", None)
        if isinstance(nested, GPIParams):
            nested = nested.to_dict()
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown keys {sorted(unknown)}")
        params = self.gpi.replace(**{**(nested or {}), **flat}) if nested or flat else self.gpi
        return replace(self, **changes, gpi=params)

    @classmethod
    def from_dict(cls, d: dict) -> Any:
        return cls().replace(**dict(d))

    @classmethod
    def recorded(cls, policy: dict) -> dict:
        """The fields of a results file's policy record that this config takes (its
        own, the nested `gpi`, GPI's flat names in older files): the overrides that
        rebuild the recorded policy on the task's preset (`replace`)."""
        known = {f.name for f in fields(cls)} | GPI_NAMES
        return {k: v for k, v in policy.items() if k in known}

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "gpi"}
        d["gpi"] = self.gpi.to_dict()
        return d

    def flat(self) -> dict:
        """Every field by its own name (GPI's and the runtime's at the top)."""
        d = self.to_dict()
        gpi = d.pop("gpi")
        runtime = gpi.pop("runtime")
        return {**d, **gpi, **runtime}

    def changes(self) -> dict:
        """The fields that differ from the class's defaults, flat (sweep records)."""
        base = type(self)().flat()
        return {k: v for k, v in self.flat().items() if base[k] != v}


class ObservationWrapper:
    """A controller that converts observations first (an encoder), as Gymnasium's
    ObservationWrapper does for envs: ``act(obs) = controller.act(observe(obs))``, so
    the conversion is timed as part of the policy call. An `observe` with a
    `reset(env_ids)` method (an encoder with per-env history) is reset with the envs.
    Everything else is the wrapped controller's."""

    def __init__(self, controller: Controller, observe):
        self.controller, self.observe = controller, observe

    @property
    def queried(self) -> np.ndarray:
        return self.controller.queried

    def reset(self, seed=None, env_ids=None) -> None:
        self.controller.reset(seed=seed, env_ids=env_ids)
        if hasattr(self.observe, "reset"):
            self.observe.reset(env_ids)

    def begin(self, env_id: int, obs) -> None:
        self.controller.begin(env_id, obs)

    def act(self, obs) -> np.ndarray:
        return self.controller.act(self.observe(obs))

    def explain_last(self, env_id: int) -> dict | None:
        return self.controller.explain_last(env_id)

    def record_steps(self, on: bool) -> None:
        self.controller.record_steps(on)

    def step_record(self, env_id: int) -> dict | None:
        return self.controller.step_record(env_id)

    def episode_info(self, env_id: int) -> dict:
        return self.controller.episode_info(env_id)

    def timings(self) -> dict[str, list[float]]:
        return self.controller.timings()

    @property
    def nbytes(self) -> int:
        return int(self.controller.nbytes)

    def to_dict(self) -> dict:
        return self.controller.to_dict()
