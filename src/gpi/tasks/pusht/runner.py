"""The evaluation harness's runner for PushT: a vector env and a batched controller."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from gpi.data.pusht import load_extra_pusht_demos, load_pusht_lowdim
from gpi.eval.harness import episode_stream_seed
from gpi.eval.protocols import PROTOCOLS
from gpi.tasks.pusht.adapter import WORKSPACE
from gpi.tasks.pusht.baselines import DPController, KNNController, build_knn_policy
from gpi.tasks.pusht.config import (
    PushTConfig,
    add_pusht_demos,
    build_pusht_policy,
    load_policy_file,
    select_pusht_demos,
)
from gpi.tasks.pusht.controller import PushTController
from gpi.tasks.pusht.encoders import (
    DEFAULT_POSE_CHECKPOINT,
    ENCODERS,
    POSE_ENCODERS,
    PixelStateEncoder,
    load_encoder,
    shipped_checkpoint,
)
from gpi.tasks.pusht.env import OBS_TYPES, dp_initial_state, make_env
from gpi.tasks.pusht.latent import (
    DEFAULT_CHECKPOINTS,
    LatentObservationEncoder,
    build_latent_policy,
    latent_database,
    load_latent_encoder,
)

__all__ = ["PushTEpisodeRunner"]

# the step limit of every PushT protocol (gym-pusht's own), when the caller gives none
MAX_STEPS = PROTOCOLS["dp"].max_steps


class PushTEpisodeRunner:
    """One worker's vector env + batched controller for the evaluation harness.

    spec: {"config": PushTConfig dict} or {"policy_file": path}, and
    optionally {"data": zarr path} (default: the demos embedded in gpi),
    {"demo_episodes": [i, …]} (fit on these episodes of it only),
    {"extra_demos": [path, …]} (more demos, e.g. `gpi data generate pusht`,
    appended with `GPIPolicy.add`; {"extra_episodes": N}: their first N
    episodes only), {"record": ["states", "actions",
    "images"]} (each episode's env states, actions and 96×96 renders per step,
    returned as artifacts), {"envs": B} (episodes stepped together, default 1).

    `run_batch` plays a list of episodes on a gymnasium `SyncVectorEnv` of B
    PushT envs: each step is one `act_batch`-style call for all running
    envs; an env that finishes takes the next episode. Every episode's env
    and random stream depend only on its own seeds, so results do not depend
    on B (tested).
    """

    def __init__(self, spec: dict):
        self.spec = spec
        self.n_envs = int(spec.get("envs", 1))
        self.reset_rule = spec.get("reset", "dp")
        if self.reset_rule not in ("dp", "env"):
            raise ValueError(f"reset: expected 'dp' or 'env', got {self.reset_rule!r}")
        if self.n_envs < 1:
            raise ValueError(f"envs: expected >= 1 environments, got {self.n_envs}")
        self.obs = spec.get("obs", "state")
        if self.obs not in OBS_TYPES:
            raise ValueError(f"obs: expected one of {sorted(OBS_TYPES)}, got {self.obs!r}")
        kind = spec.get("encoder", "segment") if self.obs == "pixels" else None
        if kind is not None and kind not in ENCODERS:
            raise ValueError(f"encoder: expected one of {ENCODERS}, got {kind!r}")
        latent = kind in ENCODERS and kind not in POSE_ENCODERS
        self.kind = spec.get("policy", "gpi")  # gpi, or a baseline (gpi.tasks.pusht.baselines)
        if self.kind not in ("gpi", "knn", "dp"):
            raise ValueError(f"policy: expected one of ('gpi', 'knn', 'dp'), got {self.kind!r}")
        if self.kind != "gpi" and (latent or spec.get("policy_file")):
            raise ValueError(
                f"policy {self.kind!r}: runs on states or pose encoders, no policy file"
            )
        if self.kind == "dp" and self.obs != "state":
            raise ValueError("policy 'dp': the state-based Diffusion Policy needs obs 'state'")
        self.record = tuple(spec.get("record") or ())
        unknown = set(self.record) - {"states", "actions", "images"}
        if unknown:
            raise ValueError(f"record: expected states, actions, images; got {sorted(unknown)}")
        extra = [str(p) for p in spec.get("extra_demos") or ()]
        if extra and (latent or self.kind == "dp"):
            raise ValueError("extra_demos: for GPI and kNN on states or pose encoders")
        if latent and spec.get("demo_episodes") is not None:
            raise ValueError(f"demo_episodes: a latent encoder ({kind}) uses all its demos")
        if spec.get("policy_file"):
            if latent:
                raise ValueError(f"policy_file: a latent encoder ({kind}) builds its own policy")
            if spec.get("demo_episodes") is not None:
                raise ValueError("demo_episodes: not with a policy file (its demos are fixed)")
            self.policy, self.config = load_policy_file(spec["policy_file"])
        else:
            self.config = PushTConfig.from_dict(spec["config"])
            states, targets = load_pusht_lowdim(spec.get("data"))
            states, targets = select_pusht_demos(states, targets, spec.get("demo_episodes"))
        extra_states, extra_targets = load_extra_pusht_demos(extra, spec.get("extra_episodes"))
        self.encoder = None
        if latent:
            estimator, folder = load_latent_encoder(kind, spec.get("checkpoint"))
            latents = latent_database(estimator, folder, spec.get("data"))
            self.policy = build_latent_policy(self.config, latents, states, targets)
            self.encoder = LatentObservationEncoder(estimator, self.n_envs)
        elif self.kind == "knn":
            states, targets = states + extra_states, targets + extra_targets
            self.policy = build_knn_policy(self.config, states, targets)
            self.n_demos = len(states)
        elif self.kind == "dp":
            from gpi.baselines.diffusion import DiffusionPolicy

            if not spec.get("checkpoint"):
                raise ValueError("policy 'dp': --checkpoint DIR (from `gpi baseline train dp`)")
            self.policy = DiffusionPolicy.load(spec["checkpoint"], spec.get("sampler", "ddim10"))
            self.n_demos = len(states)
        else:
            if not spec.get("policy_file"):
                self.policy = build_pusht_policy(self.config, states, targets)
            if extra_states:
                add_pusht_demos(self.policy, self.config, extra_states, extra_targets)
        self.n_extra = len(extra_states)
        if kind is not None and not latent:
            self.encoder = PixelStateEncoder(load_encoder(kind, spec.get("checkpoint")))
        self._vec = None

    def describe(self) -> dict:
        d = self._describe()
        if self.reset_rule != "dp":  # the dp rule is every other PushT protocol's
            d["result"] = {"reset_rule": "gym-pusht's own: env.reset(seed=s), as lerobot-eval"}
        return d

    def _describe(self) -> dict:
        encoder = None
        if self.encoder is not None:
            encoder = self.encoder.estimator.to_dict()
            if encoder["kind"] == "segment":
                encoder["calibration"] = "calibrate_segment_encoder(n_images=300, seed=0)"
            else:
                encoder["checkpoint"] = self.spec.get("checkpoint") or "shipped"
                encoder["train_seconds"] = _train_seconds(
                    encoder["kind"], self.spec.get("checkpoint")
                )
        if self.kind != "gpi":
            return self._describe_baseline(encoder)
        return {
            "policy": {
                "name": "gpi",
                "obs": self.obs,
                "encoder": encoder,
                "config": self.config.to_dict(),
                "params": self.policy.get_config(),
                "policy_file": self.spec.get("policy_file"),
                "data": self.spec.get("data") or "embedded",
                "demo_episodes": self.spec.get("demo_episodes"),
                "extra_demos": self.spec.get("extra_demos") or [],
                "extra_episodes": self.spec.get("extra_episodes"),
                "n_demos": self.policy.demos_.n_episodes,
                "n_extra_demos": self.n_extra,
            },
            "n_demo_states": self.policy.demos_.n_states,
            "policy_bytes": self.policy.nbytes
            + (self.encoder.estimator.nbytes if self.encoder is not None else 0),
            "max_steps": MAX_STEPS,
        }

    def _describe_baseline(self, encoder) -> dict:
        p = self.policy
        if self.kind == "knn":
            name, params = "knn", {"k": p.k, "beta": p.beta, "distance_unit": p.unit_}
            n_states, parameters = int(p.states_.shape[0]), 0
        else:
            name = f"dp-{p.sampler}-{p.config.size}"
            params = {**p.config.to_dict(), "sampler": p.sampler}
            n_states, parameters = None, p.parameters
        return {
            "policy": {
                "name": name,
                "obs": self.obs,
                "encoder": encoder,
                "config": self.config.to_dict(),
                "params": params,
                "checkpoint": self.spec.get("checkpoint") if self.kind == "dp" else None,
                "data": self.spec.get("data") or "embedded",
                "extra_demos": self.spec.get("extra_demos") or [],
                "n_demos": self.n_demos,
                "parameters": parameters,
                "epochs": getattr(p, "trained_epochs", None),
                "train_seconds": getattr(p, "train_seconds", None),
            },
            "n_demo_states": n_states,
            "policy_bytes": p.nbytes
            + (self.encoder.estimator.nbytes if self.encoder is not None else 0),
            "max_steps": MAX_STEPS,
        }

    def _controller(self):
        if self.kind == "knn":
            return KNNController(self.policy, self.config, n_envs=self.n_envs)
        if self.kind == "dp":
            return DPController(self.policy, n_envs=self.n_envs)
        return PushTController(self.policy, self.config, n_envs=self.n_envs)

    def _vector(self):
        if self._vec is None:
            import gymnasium as gym
            from gymnasium.vector import AutoresetMode

            self._vec = gym.vector.SyncVectorEnv(
                [lambda: make_env(self.obs)] * self.n_envs, autoreset_mode=AutoresetMode.DISABLED
            )
            self._vec.reset(seed=0)  # every env once, so single envs can be reset alone
            self.controller = self._controller()
        return self._vec, self.controller

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        """Play `jobs` [(env seed, policy seed, video path or None), …].

        Returns {"episodes": [{max_reward, success, steps}, …] in job order,
        "call_us": wall time of each batched policy call after the first (with
        pixels: the encoder included), "per_query_us": the same divided by the
        envs it served, "step_us"}.
        """

        vec, ctl = self._vector()
        B = self.n_envs
        pending = list(range(len(jobs)))[::-1]
        episodes: list = [None] * len(jobs)
        job_of = np.full(B, -1)
        reward = np.zeros(B)
        count = np.zeros(B, dtype=np.int64)
        frames: list = [None] * B
        traces: list = [None] * B  # what `record` asks for, per env: lists per step
        raw: dict = {}  # the envs' last observations, by key (state: one key)

        def keep(o, i=None) -> None:
            # store the env observation o (all envs, or env i's row)
            items = o.items() if isinstance(o, dict) else [("state", o)]
            for k, v in items:
                if i is None or k not in raw:
                    raw[k] = np.array(v)
                else:
                    raw[k][i] = v[i]

        def start(i: int) -> None:
            # the next episode in env i (or a stand-in reset when none is left, so
            # the idle env can keep stepping unseen)
            k = pending.pop() if pending else -1
            seed, policy_seed, video = jobs[k] if k >= 0 else (jobs[0][0], 0, None)
            mask = np.zeros(B, dtype=bool)
            mask[i] = True
            options = {"reset_mask": mask}
            if self.reset_rule == "dp":
                options["reset_to_state"] = dp_initial_state(seed)
            o, _ = vec.reset(seed=[seed if j == i else None for j in range(B)], options=options)
            keep(o, i)
            ctl.reset(seed=[episode_stream_seed(policy_seed, seed)], env_ids=[i])
            if self.encoder is not None:
                self.encoder.reset([i])
            job_of[i], reward[i], count[i] = k, 0.0, 0
            frames[i] = [] if video else None
            traces[i] = {key: [] for key in self.record}

        for i in range(B):
            start(i)
        call_us, per_query_us, step_us = [], [], []
        first = True
        while np.any(job_of >= 0):
            t0 = time.perf_counter()
            # the encoder is part of the policy step
            obs = raw["state"].astype(np.float64) if self.encoder is None else self.encoder(raw)
            action = ctl.act(obs)
            dt = (time.perf_counter() - t0) * 1e6
            active = job_of >= 0
            if not first:  # the first call is the warm-up
                step_us.append(dt)
                if np.any(ctl.queried & active):
                    call_us.append(dt)
                    per_query_us.append(dt / active.sum())
            first = False
            for i in np.flatnonzero(active & np.array([f is not None for f in frames])):
                frames[i].append(_frame(vec.envs[i], ctl, obs, action, i))
            if self.record:
                for i in np.flatnonzero(active):
                    _record(traces[i], vec.envs[i].unwrapped, np.asarray(action)[i])
            obs_next, r, terminated, truncated, info = vec.step(action)
            success = info.get("is_success", terminated)
            keep(obs_next)
            for i in np.flatnonzero(active):
                count[i] += 1
                reward[i] = max(reward[i], float(r[i]))
                done = bool(success[i]) or bool(truncated[i]) or count[i] >= max_steps
                if not done:
                    continue
                k = int(job_of[i])
                if frames[i] is not None:
                    from gpi.eval.video import write_mp4

                    frames[i].append(_frame(vec.envs[i], ctl, obs, None, i))
                    write_mp4(jobs[k][2], frames[i])
                episodes[k] = {
                    # gym-pusht's coverage (shapely) can differ in the last bit between
                    # env instances for the same block pose; 12 decimals keep result
                    # files identical
                    "max_reward": round(float(reward[i]), 12),
                    "success": bool(success[i]),
                    "steps": int(count[i]),
                    # the rows of a replay buffer: the state before each action
                    **{f"_{key}": np.array(v) for key, v in traces[i].items()},
                }
                start(i)
            # idle envs that ended stay reset (a disabled-autoreset vector env
            # refuses to step a finished env)
            for i in np.flatnonzero(~active & (np.asarray(terminated) | np.asarray(truncated))):
                start(i)
        return {
            "episodes": episodes,
            "call_us": call_us,
            "per_query_us": per_query_us,
            "step_us": step_us,
        }


def _record(trace: dict, env, action: np.ndarray) -> None:
    """Append the env's state (the replay buffer's [agent xy, block xy, angle mod 2π],
    whatever the observation type), the action and the 96×96 render to `trace`."""
    if "states" in trace:
        angle = env.block.angle % (2 * np.pi)
        trace["states"].append(np.r_[tuple(env.agent.position), tuple(env.block.position), angle])
    if "actions" in trace:
        trace["actions"].append(np.array(action, dtype=np.float64))
    if "images" in trace:
        trace["images"].append(env._render(visualize=False))


def _train_seconds(kind: str, checkpoint: str | None) -> float | None:
    """Training time recorded in an encoder checkpoint's config.json (for PCA: its
    backbone's training plus the fit)."""
    shipped = {"pose": DEFAULT_POSE_CHECKPOINT, **DEFAULT_CHECKPOINTS}
    folder = checkpoint or shipped_checkpoint(shipped[kind])
    try:
        meta = json.loads((Path(folder) / "config.json").read_text())
    except (OSError, ValueError):
        return None
    return meta.get("train_seconds")


def _frame(env, ctl: PushTController, obs, action, i: int = 0) -> np.ndarray:
    """Env i's frame with the chosen demo agent point (orange ring) and the target
    (red cross)."""
    import cv2

    img = np.ascontiguousarray(env.render())
    scale = img.shape[0] / WORKSPACE
    demo_pt = ctl.chosen_agent_point(obs, i)
    if demo_pt is not None:
        c = tuple(int(v) for v in np.round(demo_pt * scale))
        cv2.circle(img, c, 9, (255, 140, 0), 2)
    if action is not None:
        a = np.asarray(action).reshape(-1, 2)[i]
        c = tuple(int(v) for v in np.round(a * scale))
        cv2.drawMarker(img, c, (220, 40, 40), cv2.MARKER_CROSS, 14, 2)
    return img
