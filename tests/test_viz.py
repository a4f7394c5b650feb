"""Rerun recordings (gpi.eval.viz), read back with Rerun's own reader: the entities, the
number of steps, and the logged weights and actions against the runtime's record and
against `explain` of the observed state."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
pytest.importorskip("gym_pusht")

from gpi.cli import main  # noqa: E402
from gpi.control import ObservationWrapper  # noqa: E402
from gpi.eval.episodes import run_episodes  # noqa: E402
from gpi.eval.viz import read_recording, select_episodes  # noqa: E402
from gpi.tasks.pusht.config import PUSHT_PRESETS  # noqa: E402
from gpi.tasks.pusht.runner import PushTEpisodeEnv, PushTEpisodeRunner  # noqa: E402

STEPS = 12
PUSHT_ENTITIES = {"/camera", "/env/observation", "/env/action", "/gpi/query", "/gpi/queried",
                  "/gpi/excluded", "/gpi/demo", "/gpi/kappa", "/gpi/distance", "/gpi/weight",
                  "/gpi/dominant", "/gpi/progression", "/gpi/attraction", "/gpi/action",
                  "/gpi/flows/progression", "/gpi/flows/attraction", "/world/demo_0",
                  "/world/kappa_0", "/block/demo_0", "/block/kappa_0"}  # fmt: skip


class Spy(ObservationWrapper):
    """The controller as it is, keeping every step record the loop asked for."""

    def __init__(self, controller):
        super().__init__(controller, lambda obs: obs)
        self.records = []

    def step_record(self, env_id):
        rec = self.controller.step_record(env_id)
        self.records.append(rec)
        return rec


def test_recording_matches_the_runtime_record(tmp_path):
    # the tuned preset: suppression on (the record holds the excluded states)
    runner = PushTEpisodeRunner({"config": PUSHT_PRESETS["tuned"].to_dict(), "envs": 1})
    spy = Spy(runner._controller())
    env = PushTEpisodeEnv("state", 1, runner.reset_rule, runner.record)
    out = run_episodes(env, spy, [(100000, 0, str(tmp_path / "ep.rrd"))], STEPS)
    path = Path(out["episodes"][0]["_recording"])
    assert path.name == "pusht_ep_fail.rrd" and path.exists()
    assert not list(tmp_path.glob(".*"))  # no temp file left
    rec = read_recording(path)
    assert PUSHT_ENTITIES <= set(rec["entities"])
    assert rec["steps"]["/gpi/weight"] == list(range(STEPS))
    assert rec["episode"]["seed"] == 100000 and rec["episode"]["steps"] == STEPS
    assert len(spy.records) == STEPS
    for t in (0, 5, STEPS - 1):
        r = spy.records[t]
        np.testing.assert_array_equal(rec["scalars"]["/gpi/weight"][t], r["weight"])
        np.testing.assert_array_equal(rec["scalars"]["/gpi/action"][t], r["action"])
        np.testing.assert_array_equal(rec["scalars"]["/gpi/query"][t], r["query"])
        np.testing.assert_array_equal(rec["scalars"]["/gpi/demo"][t], r["demo"])
        assert rec["scalars"]["/gpi/excluded"][t, 0] == r["excluded"].size
    assert rec["scalars"]["/gpi/excluded"][1:, 0].min() > 0  # M = 2: the last queries' states
    # Rerun's own CLI, installed with rerun-sdk beside this interpreter
    exe = Path(sys.executable).parent / "rerun"
    exe = str(exe) if exe.exists() else shutil.which("rerun")
    assert exe, "rerun-sdk's `rerun` command is not installed"
    done = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_gpi_viz_records_the_episode_explain_describes(tmp_path):
    """Without noise, suppression, commitment or horizon, each logged step is `explain` of the
    observed state: the same weights and action."""
    out = tmp_path / "one.rrd"
    args = ["viz", "pusht", "--seed", "100001", "--max-steps", str(STEPS), "--demos", "human",
            "--suppress-steps", "0", "--commit-margin", "0", "--out", str(out),
            "--quiet"]  # fmt: skip
    assert main(args) == 0
    rec = read_recording(out)
    assert rec["steps"]["/gpi/weight"] == list(range(STEPS))
    cfg = PUSHT_PRESETS["human"].replace(suppress_steps=0, commit_margin=0.0)
    ctl = PushTEpisodeRunner({"config": cfg.to_dict(), "envs": 1})._controller()
    for t in (0, 4, STEPS - 1):
        e = ctl.explain(rec["scalars"]["/env/observation"][t])
        np.testing.assert_allclose(
            rec["scalars"]["/gpi/weight"][t], e["weight"], rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(rec["scalars"]["/gpi/action"][t], e["action"], rtol=0, atol=1e-9)
    assert rec["scalars"]["/gpi/excluded"].max() == 0


def test_gpi_eval_viz_records_failures_and_a_success(tmp_path):
    res = tmp_path / "r.json"
    viz = tmp_path / "viz"
    args = ["eval", "pusht", "--seed", "100000", "--episodes", "2", "--max-steps", "8",
            "--workers", "1", "--out", str(res), "--viz", str(viz), "--quiet"]  # fmt: skip
    assert main(args) == 0
    names = sorted(p.name for p in viz.glob("*.rrd"))
    assert names == ["pusht_seed100000_policy0_fail.rrd", "pusht_seed100001_policy0_fail.rrd"]


def test_select_episodes():
    eps = [{"seed": s, "policy_seed": 0, "success": s in (3, 5)} for s in range(8)]
    assert select_episodes(eps) == [(0, 0), (1, 0), (2, 0), (3, 0)]
    assert select_episodes(eps, 2) == [(0, 0), (1, 0)]


def test_viz_refuses_a_non_recording_out(tmp_path, capsys):
    assert main(["viz", "pusht", "--seed", "1", "--out", str(tmp_path / "x.json")]) != 0
    assert "expected a .rrd file" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_maze_recording_names_the_planned_demo(tmp_path):
    pytest.importorskip("gymnasium_robotics")
    demos, out = tmp_path / "umaze.npz", tmp_path / "maze.rrd"
    assert main(["data", "generate", "maze", "--maze", "umaze", "--episodes", "200", "--seed",
                 "1", "--out", str(demos), "--quiet"]) == 0  # fmt: skip
    assert main(["viz", "maze", "--maze", "umaze", "--seed", "3", "--demos", str(demos),
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    rec = read_recording(out)
    assert {"/state/demo_0", "/state/kappa_0", "/gpi/weight"} <= set(rec["entities"])
    n = rec["episode"]["steps"]
    assert rec["steps"]["/gpi/weight"] == list(range(n))
    # K = 1: the planned suffix, named by its demo in the planner's set; κ moves on
    assert np.all(rec["scalars"]["/gpi/weight"] == 1.0)
    assert len(set(rec["scalars"]["/gpi/demo"][:, 0])) == 1
    assert rec["scalars"]["/gpi/kappa"][-1, 0] > rec["scalars"]["/gpi/kappa"][0, 0]
    # κ's point is drawn on the suffix where the follower found it (κ counts from the
    # planned demo's first step, the suffix from the plan's): within d(x | Γ) of the agent
    # up to half a sample (before: it was drawn plan_step samples further on)
    point = rec["points"]["/state/kappa_0"][:10, 0]
    agent = rec["scalars"]["/env/observation"][:10, :2]
    gap = np.linalg.norm(point - agent, axis=1) - rec["scalars"]["/gpi/distance"][:10, 0]
    assert np.all(gap < 0.06), gap
    # the overlay video without Rerun: top views naming the demo followed
    video = tmp_path / "video"
    assert main(["eval", "maze", "--maze", "umaze", "--seed", "3", "--episodes", "1", "--demos",
                 str(demos), "--video", str(video), "--quiet"]) == 0  # fmt: skip
    (mp4,) = video.glob("maze_umaze_seed3_policy0_*.mp4")
    import av

    with av.open(str(mp4)) as f:
        frames = [x.to_ndarray(format="rgb24") for x in f.decode(video=0)]
    assert len(frames) == n + 1 and frames[0].shape[2] == 3
    band = frames[0][:24].astype(int)  # the label "demo D t=T", orange, in the top band
    assert np.count_nonzero((band[..., 0] > 180) & (band[..., 2] < 120)) > 20
    assert not np.array_equal(frames[0], frames[-1])  # the agent moved


def test_a_pixels_recording_logs_the_camera_image_and_the_agent_position(tmp_path):
    """A dict observation of one env (rows with a leading axis of 1): its vector is the
    agent position, its image the 96×96 pixels (before: neither was logged)."""
    out = tmp_path / "px.rrd"
    assert main(["viz", "pusht", "--obs", "pixels", "--seed", "100000", "--max-steps", "4",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    rec = read_recording(out)
    assert {"/env/pixels", "/env/observation", "/gpi/weight"} <= set(rec["entities"])
    assert rec["scalars"]["/env/observation"].shape == (4, 2)
