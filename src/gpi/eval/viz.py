"""Rerun recordings of episodes: why the policy acted as it did, step by step.

An episode job whose artifact path ends in ``.rrd`` (`gpi.eval.episodes`) keeps,
per step, the controller's `step_record` (the runtime's `StepRecord` row and
the composed demos as curves), the observation, the env action and the frame,
and `write_recording` logs them with rerun-sdk (the `viz` extra; imported only
here, when a recording is written). Entities, on the timeline "step":

* ``camera``: the task's frame (where it has one);
* ``env/observation``, ``env/action``: what the env gave and took (a dict
  observation: its vectors, and its images as ``env/<key>``), and
  ``env/reward``, ``env/success``: what that action brought;
* ``gpi/query``: the state the search ran from (noise included), ``gpi/queried``
  (1: a search, 0: a step along the plan of an action horizon),
  ``gpi/excluded`` (how many demo states the search left out);
* ``gpi/demo``, ``gpi/kappa``, ``gpi/distance``, ``gpi/weight``: one series per
  composed slot k (demo index, κ within it, d(x | Γ), weight), and
  ``gpi/dominant``: the demo that weighed most, with a text line when it changes;
* ``gpi/progression``, ``gpi/attraction``: Σ_k w_k λ1 u_k and Σ_k w_k (−λ2 ∇d),
  ``gpi/action`` their sum as the runtime gave it (after smoothing), and
  ``gpi/flows/progression``, ``gpi/flows/attraction``: the (K, m) terms;
* ``<view>/demo_k`` (a line strip: demo k's whole path) and ``<view>/kappa_k``
  (a point: κ on it), for each of the task's views (`Adapter.curves`: PushT
  "world" and "block", the maze's and robomimic's "state", ALOHA's grasp
  points; Adroit has none).

The episode (seed, policy seed, success, steps) is a recording property.
`read_recording` reads a file back with Rerun's own reader into arrays.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = [
    "write_recording",
    "read_recording",
    "plot_recording",
    "select_episodes",
    "require_rerun",
    "RECORDING_SUFFIX",
]

RECORDING_SUFFIX = ".rrd"
SLOT_SERIES = ("demo", "kappa", "distance", "weight")


def require_rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ImportError("recordings need rerun-sdk: pip install 'gpi-imitation[viz]'") from None
    return rr


def write_recording(path: str | Path, steps: list[dict], info: dict) -> Path:
    """Log an episode's `steps` ({"frame", "observation", "action", "gpi"}) to a .rrd file
    (written to a temp file, then renamed)."""
    rr = require_rerun()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.rrd")
    rec = rr.RecordingStream("gpi", recording_id=f"{path.stem}")
    try:
        rec.save(str(tmp))
        rec.send_property(
            "episode", rr.AnyValues(**{k: v for k, v in info.items() if v is not None})
        )
        dominant = None
        for t, step in enumerate(steps):
            rec.set_time("step", sequence=t)
            if step.get("frame") is not None:
                # JPEG: a 300-step episode of 480×480 frames is then a few MB, not 200
                image = rr.Image(np.ascontiguousarray(step["frame"][..., :3]))
                rec.log("camera", image.compress(jpeg_quality=85))
            for name in ("observation", "action"):
                v = _vector(step.get(name))
                if v is not None:
                    rec.log(f"env/{name}", rr.Scalars(v))
            for key, image in _images(step.get("observation")).items():  # what a camera saw
                rec.log(f"env/{key}", rr.Image(image))
            if step.get("reward") is not None:  # the reward and success the action brought
                rec.log("env/reward", rr.Scalars([step["reward"]]))
            if "success" in step:
                rec.log("env/success", rr.Scalars([float(step["success"])]))
            g = step.get("gpi")
            if g is None:
                continue
            used = g["demo"] >= 0
            rec.log("gpi/query", rr.Scalars(np.asarray(g["query"], np.float64)))
            rec.log("gpi/queried", rr.Scalars([float(g["queried"])]))
            rec.log("gpi/excluded", rr.Scalars([float(np.size(g["excluded"]))]))
            for name, key in zip(SLOT_SERIES, ("demo", "index", "distance", "weight")):
                rec.log(f"gpi/{name}", rr.Scalars(np.asarray(g[key], np.float64)))
            w = np.where(used, g["weight"], 0.0)[:, None]
            prog = np.where(used[:, None], g["progression"], 0.0)
            attr = np.where(used[:, None], g["attraction"], 0.0)
            rec.log("gpi/progression", rr.Scalars(np.sum(w * prog, axis=0)))
            rec.log("gpi/attraction", rr.Scalars(np.sum(w * attr, axis=0)))
            rec.log("gpi/action", rr.Scalars(np.asarray(g["action"], np.float64)))
            rec.log("gpi/flows/progression", rr.Tensor(prog, dim_names=["k", "action"]))
            rec.log("gpi/flows/attraction", rr.Tensor(attr, dim_names=["k", "action"]))
            top = int(g["demo"][int(np.argmax(np.where(used, g["weight"], -1.0)))])
            rec.log("gpi/dominant", rr.Scalars([float(top)]))
            if top != dominant:
                rec.log("gpi/log", rr.TextLog(f"step {t}: demo {top} dominates"))
                dominant = top
            start = g.get("curve_start", 0.0)  # κ of each curve's first point
            for k, curves in enumerate(g.get("curves") or []):
                kappa = float(g["index"][k]) - start
                for view, pts in curves.items():
                    _log_curve(rr, rec, f"{view}/demo_{k}", f"{view}/kappa_{k}", pts, kappa,
                               label=f"demo {int(g['demo'][k])} (k={k})")  # fmt: skip
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _vector(v) -> np.ndarray | None:
    """A 1-D numeric array of an observation or action (a dict: its vector entries, in
    order; one env's rows may keep a leading axis of 1)."""
    if v is None:
        return None
    if isinstance(v, dict):
        parts = [np.ravel(x) for x in v.values() if np.squeeze(np.asarray(x)).ndim == 1]
        return np.concatenate(parts).astype(np.float64) if parts else None
    a = np.asarray(v)
    return a.astype(np.float64).ravel() if a.ndim <= 1 and a.dtype.kind in "biuf" else None


def _images(v) -> dict:
    """The image entries (H, W, 3) of a dict observation (uint8), by key."""
    if not isinstance(v, dict):
        return {}
    out = {}
    for key, x in v.items():
        x = np.squeeze(np.asarray(x))
        if x.ndim == 3 and x.shape[-1] in (3, 4) and x.dtype == np.uint8:
            out[str(key)] = np.ascontiguousarray(x[..., :3])
    return out


def _log_curve(rr, rec, strip: str, point: str, pts: np.ndarray, kappa: float, label: str):
    pts = np.asarray(pts, np.float32)
    at = pts[int(np.clip(round(kappa), 0, len(pts) - 1))][None]
    if pts.shape[1] == 2:
        rec.log(strip, rr.LineStrips2D([pts], labels=[label]))
        rec.log(point, rr.Points2D(at, radii=[4.0]))
    else:
        rec.log(strip, rr.LineStrips3D([pts], labels=[label]))
        rec.log(point, rr.Points3D(at, radii=[0.01]))


def read_recording(path: str | Path) -> dict:
    """A recording read back with Rerun's reader (`rerun.chunk.RrdReader`): {"entities":
    the entity paths, "steps": {entity: the steps logged}, "scalars": {entity: (T, c)}
    for the Scalars entities, "points": {entity: (T, P, 2|3)} for the point entities,
    "episode": the episode's properties}."""
    require_rerun()
    from rerun.chunk import RrdReader

    rows: dict = {}
    points: dict = {}
    episode: dict = {}
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        entity = str(chunk.entity_path)
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if entity == "/__properties/episode":
            episode.update({n: batch.column(n).to_pylist()[0][0] for n in names
                            if not n.startswith("rerun.")})  # fmt: skip
            continue
        if "step" not in names:
            continue
        steps = batch.column("step").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist() if "Scalars:scalars" in names else None
        for i, t in enumerate(steps):
            rows.setdefault(entity, {})[t] = None if values is None else values[i]
        for col in ("Points2D:positions", "Points3D:positions"):
            if col in names:
                for t, v in zip(steps, batch.column(col).to_pylist()):
                    points.setdefault(entity, {})[t] = v
    scalars = {
        e: np.array([v[t] for t in sorted(v)], np.float64)
        for e, v in rows.items()
        if all(x is not None for x in v.values())
    }
    points_by_step = {e: np.array([v[t] for t in sorted(v)], np.float64) for e, v in points.items()}
    return {"entities": sorted(rows), "steps": {e: sorted(v) for e, v in rows.items()},
            "scalars": scalars, "points": points_by_step, "episode": episode}  # fmt: skip


def plot_recording(path: str | Path, out: str | Path) -> Path:
    """A figure of a recording, read back with Rerun's reader: per step, each slot's
    weight and distance, the dominant demo, and the sizes of the two composed flows
    and the action (png, written to a temp file, then renamed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = read_recording(path)
    sc = rec["scalars"]
    ep = rec["episode"]
    t = np.arange(len(sc["/gpi/weight"]))
    fig, ax = plt.subplots(4, 1, figsize=(8, 8.5), sharex=True)
    for k in range(sc["/gpi/weight"].shape[1]):
        ax[0].plot(t, sc["/gpi/weight"][:, k], lw=1, label=f"slot {k}")
        ax[1].plot(t, sc["/gpi/distance"][:, k], lw=1)
    ax[0].set_ylabel("weight")
    ax[0].legend(loc="upper right", fontsize=8, ncol=3)
    ax[1].set_ylabel("d(x | Γ)")
    ax[2].step(t, sc["/gpi/dominant"][:, 0], where="post", lw=1, color="k")
    ax[2].set_ylabel("dominant demo")
    for name, colour in (("progression", "tab:blue"), ("attraction", "tab:orange"),
                         ("action", "k")):  # fmt: skip
        ax[3].plot(t, np.linalg.norm(sc[f"/gpi/{name}"], axis=1), lw=1, color=colour, label=name)
    ax[3].set_ylabel("|flow|")
    if "/env/reward" in sc:  # the reward on a second axis of the weights' panel
        twin = ax[0].twinx()
        twin.plot(t, sc["/env/reward"][:, 0], color="0.5", lw=1, ls="--")
        twin.set_ylabel("reward (dashed)")
        twin.set_ylim(0, 1.05)
    ax[3].set_xlabel("step")
    ax[3].legend(loc="upper right", fontsize=8, ncol=3)
    outcome = "success" if ep.get("success") else "failure"
    fig.suptitle(f"seed {ep.get('seed')}, policy seed {ep.get('policy_seed')}: {outcome} "
                 f"after {ep.get('steps')} steps")  # fmt: skip
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return out


def select_episodes(per_episode: list[dict], n: int | None = None) -> list[tuple[int, int]]:
    """Which episodes to record: the first `n` (seed order), or by default up to three
    failures and the first success."""
    keys = [(int(e["seed"]), int(e.get("policy_seed", 0))) for e in per_episode]
    if n is not None:
        return keys[:n]
    fails = [k for k, e in zip(keys, per_episode) if not e.get("success")][:3]
    wins = [k for k, e in zip(keys, per_episode) if e.get("success")][:1]
    return sorted(fails + wins)
