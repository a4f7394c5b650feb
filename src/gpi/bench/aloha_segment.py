"""The ALOHA segment encoder measured: pose error on held-out frames, latency, memory.

Frames: episodes of the state policy (true poses) on ALOHA heldout seeds, the top
camera rendered at 240×320 every `every` steps; the encoder runs on every step
of the episode (its hold tracking needs each step) but is scored on the rendered
ones, against the env's own object poses: position error (mm) and yaw error
(deg, modulo the object's symmetry), split into frames where the object rests on
the table (below 1 cm above its resting height) and frames where it is lifted.
Latency: the whole pixel step, segmentation, pose, the policy's search and IK,
on the rendered frames, batch 1. Memory: resident growth from building the
first pixel policy (the encoder and the fitted state policy), env already built.
"""

from __future__ import annotations

import time

import numpy as np

from gpi.bench.aloha import _rss_bytes
from gpi.frames import quat_wxyz_to_matrix, yaw_of
from gpi.tasks.aloha.env import make_aloha_env
from gpi.tasks.aloha.policy import AlohaGPI
from gpi.tasks.aloha.runner import load_aloha_demos
from gpi.tasks.aloha.segment import OBJECTS, RESTING_Z, AlohaSegmentEncoder

__all__ = ["run_segment_bench", "format_segment_rows"]


def run_segment_bench(task: str, demos: str, seeds: tuple[int, int], n_frames: int = 200,
                      every: int = 10, n_demos: int | None = 50) -> dict:  # fmt: skip
    """Pose errors over `n_frames` rendered frames, the pixel step's latency, memory."""
    env = make_aloha_env(task)  # renders on the scored steps only
    data, _ = load_aloha_demos(task, demos, n_demos)
    rss0 = _rss_bytes()
    encoder = AlohaSegmentEncoder(task)
    policy = AlohaGPI(task).fit(data)
    rss1 = _rss_bytes()
    state_policy = AlohaGPI(task).fit(data)  # moves on true poses: the frames' episodes
    rows, step_us = [], []
    for seed in range(*seeds):
        if len(rows) >= n_frames * len(OBJECTS[task]):
            break
        obs = env.reset(seed)
        state_policy.reset(seed=seed)
        policy.reset(seed=seed)
        encoder.reset()
        for t in range(400):
            frame = env.physics.render(height=240, width=320, camera_id="top")
            if t % every == 0:
                t0 = time.perf_counter()
                policy.act(encoder(obs["qpos"], frame))
                step_us.append((time.perf_counter() - t0) * 1e6)
            else:
                encoder(obs["qpos"], frame)
            if t % every == 0:
                est = encoder._last[0]
                for o, (name, _, _, sym) in enumerate(OBJECTS[task]):
                    true = obs["env_state"][7 * o : 7 * o + 7]
                    d_yaw = yaw_of(est[o][1]) - yaw_of(quat_wxyz_to_matrix(true[3:]))
                    period = 2 * np.pi / sym
                    d_yaw = (d_yaw + period / 2) % period - period / 2
                    lifted = true[2] > RESTING_Z[name] + 0.01
                    rows.append((o, lifted, np.linalg.norm(est[o][0] - true[:3]) * 1e3,
                                 abs(np.rad2deg(d_yaw))))  # fmt: skip
            obs, reward = env.step(state_policy.act(np.r_[obs["qpos"], obs["env_state"]]))
            if reward >= 4:
                break
    R = np.array(rows, dtype=np.float64)
    out = {"task": task, "seeds": list(seeds), "frames": int(len(R) // len(OBJECTS[task])),
           "every": every, "objects": {}}  # fmt: skip
    for o, (name, *_rest) in enumerate(OBJECTS[task]):
        part = R[R[:, 0] == o]
        out["objects"][name] = {}
        for label, sel in (("all", np.ones(len(part), bool)), ("resting", part[:, 1] == 0),
                           ("lifted", part[:, 1] == 1)):  # fmt: skip
            x = part[sel]
            if len(x) == 0:
                continue
            out["objects"][name][label] = {
                "n": int(len(x)),
                "pos_mm_median": float(np.median(x[:, 2])),
                "pos_mm_p95": float(np.percentile(x[:, 2], 95)),
                "yaw_deg_median": float(np.median(x[:, 3])),
                "yaw_deg_p95": float(np.percentile(x[:, 3], 95)),
            }
    out["pixel_step_us"] = {
        "p50": float(np.median(step_us)),
        "p99": float(np.percentile(step_us, 99)),
    }
    out["rss_growth_mb"] = (rss1 - rss0) / 2**20
    return out


def format_segment_rows(result: dict) -> str:
    a, b = result["seeds"]
    lines = [f"ALOHA {result['task']} segment encoder, {result['frames']} frames "
             f"(seeds {a}–{b - 1}, every {result['every']} steps)",
             "| object | frames | n | position median / p95 (mm) | yaw median / p95 (deg) |",
             "|---|---|---|---|---|"]  # fmt: skip
    for name, parts in result["objects"].items():
        for label, r in parts.items():
            lines.append(f"| {name} | {label} | {r['n']} | {r['pos_mm_median']:.1f} / "
                         f"{r['pos_mm_p95']:.1f} | {r['yaw_deg_median']:.1f} / "
                         f"{r['yaw_deg_p95']:.1f} |")  # fmt: skip
    s = result["pixel_step_us"]
    lines.append(f"pixel step p50 {s['p50'] / 1e3:.2f} ms, p99 {s['p99'] / 1e3:.2f} ms; "
                 f"resident growth {result['rss_growth_mb']:.0f} MB")  # fmt: skip
    return "\n".join(lines)
