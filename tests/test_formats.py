"""Datasets in and out: LeRobot v3.0 / v2.1, Minari, `gpi fit --data`, `gpi data convert`.

The v3.0 fixture was written by LeRobot 0.4.4's own `LeRobotDataset.create`
(tests/fixtures/lerobot/make_fixtures.py says how); v2.1 folders are written here
to the letter of LeRobot's v2.1 layout (one parquet per episode, episodes.jsonl,
one mp4 per episode); Minari datasets with Minari's own writer.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("av")

from gpi.data import load_demos  # noqa: E402
from gpi.data.lerobot import encode_video, read_lerobot  # noqa: E402

FIXTURES = Path(__file__).parent / "fixtures" / "lerobot"
V30 = FIXTURES / "v30_tiny"
LENGTHS = (7, 5, 9)
PUSHT_ZARR = Path(__file__).parents[2] / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"


def expected(e: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What make_fixtures.py wrote at (episode e, frames t)."""
    state = np.stack([np.full_like(t, e), t, e * t], 1) / 10
    env = np.stack([np.full_like(t, -e), t], 1)
    action = np.stack([e + t, e - t], 1) / 10
    grey = 20 * e + 10 * t
    return state, env, action, grey


def test_v30_fixture_from_lerobot_reads_states_actions_names_and_frames():
    d = read_lerobot(
        V30,
        state_keys=["observation.state", "observation.environment_state"],
        image_keys=["observation.image"],
    )
    assert d.format == "lerobot" and d.info["codebase_version"] == "v3.0"
    assert [len(o) for o in d.observations] == list(LENGTHS)
    assert d.info["feature_names"]["observation.state"] == ["x", "y", "xy"]
    assert d.info["feature_names"]["action"] == ["vx", "vy"]
    assert d.info["state_slices"] == {
        "observation.state": (0, 3),
        "observation.environment_state": (3, 5),
    }
    for e, n in enumerate(LENGTHS):
        t = np.arange(n, dtype=np.float64)
        state, env, action, grey = expected(e, t)
        np.testing.assert_allclose(d.observations[e], np.c_[state, env], atol=1e-6)
        np.testing.assert_allclose(d.actions[e], action, atol=1e-6)
        frames = d.extras["observation.image"][e]
        assert frames.shape == (n, 32, 32, 3) and frames.dtype == np.uint8
        # AV1 is lossy: each frame is its own grey level to within a few units
        np.testing.assert_allclose(frames.reshape(n, -1).mean(1), grey, atol=3)


def test_auto_detection_and_load_demos_defaults():
    d = load_demos(V30)  # observation.state, action
    assert d.format == "lerobot" and d.observations[0].shape[1] == 3
    d = load_demos(V30, episodes=[2])
    assert d.n_episodes == 1 and len(d.observations[0]) == 9


def test_av1_is_decoded_here():
    import av

    assert "libdav1d" in av.codecs_available or "av1" in av.codecs_available
    with av.open(str(V30 / "videos" / "observation.image" / "chunk-000" / "file-000.mp4")) as c:
        assert c.streams.video[0].codec_context.name in ("av1", "libdav1d")


# -- v2.1, written to the letter of its layout -----------------------------------------------
def write_v21(root: Path, lengths=LENGTHS, fps: int = 10, video_short_by: int = 0) -> Path:
    info = {
        "codebase_version": "v2.1",
        "robot_type": None,
        "total_episodes": len(lengths),
        "total_frames": int(sum(lengths)),
        "total_tasks": 1,
        "total_videos": len(lengths),
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/"
        "episode_{episode_index:06d}.mp4",
        "features": {
            "observation.state": {
                "dtype": "float32",
                "shape": [3],
                "names": {"motors": ["x", "y", "xy"]},
            },
            "action": {"dtype": "float32", "shape": [2], "names": {"motors": ["vx", "vy"]}},
            "observation.image": {
                "dtype": "video",
                "shape": [32, 32, 3],
                "names": ["height", "width", "channel"],
            },
            **{
                k: {"dtype": dt, "shape": [1], "names": None}
                for k, dt in [
                    ("timestamp", "float32"),
                    ("frame_index", "int64"),
                    ("episode_index", "int64"),
                    ("index", "int64"),
                    ("task_index", "int64"),
                ]
            },
        },
    }
    (root / "meta").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "videos" / "chunk-000" / "observation.image").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "t"}) + "\n")
    lines, start = [], 0
    for e, n in enumerate(lengths):
        t = np.arange(n, dtype=np.float64)
        state, _, action, grey = expected(e, t)
        table = pa.table(
            {
                "observation.state": pa.FixedSizeListArray.from_arrays(
                    pa.array(state.astype(np.float32).ravel()), 3
                ),
                "action": pa.FixedSizeListArray.from_arrays(
                    pa.array(action.astype(np.float32).ravel()), 2
                ),
                "timestamp": pa.array((t / fps).astype(np.float32)),
                "frame_index": pa.array(t.astype(np.int64)),
                "episode_index": pa.array(np.full(n, e, np.int64)),
                "index": pa.array(start + t.astype(np.int64)),
                "task_index": pa.array(np.zeros(n, np.int64)),
            }
        )
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{e:06d}.parquet")
        frames = np.repeat(grey.astype(np.uint8)[:, None, None, None], 32, 1)
        frames = np.repeat(np.repeat(frames, 32, 2), 3, 3)[: n - video_short_by]
        encode_video(
            root / "videos" / "chunk-000" / "observation.image" / f"episode_{e:06d}.mp4",
            frames,
            fps,
        )
        lines.append(json.dumps({"episode_index": e, "tasks": ["t"], "length": n}))
        start += n
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return root


def test_v21_folder_reads_the_same_values(tmp_path):
    root = write_v21(tmp_path / "v21")
    d = load_demos(root, image_keys=["observation.image"])
    assert d.info["codebase_version"] == "v2.1"
    assert d.info["feature_names"]["observation.state"] == ["x", "y", "xy"]
    for e, n in enumerate(LENGTHS):
        state, _, action, grey = expected(e, np.arange(n, dtype=np.float64))
        np.testing.assert_allclose(d.observations[e], state, atol=1e-6)
        np.testing.assert_allclose(d.actions[e], action, atol=1e-6)
        np.testing.assert_allclose(
            d.extras["observation.image"][e].reshape(n, -1).mean(1), grey, atol=3
        )


# -- clear errors ---------------------------------------------------------------------------
def test_a_folder_that_is_no_format_is_refused(tmp_path):
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="no demonstration reader recognises it"):
        load_demos(tmp_path / "stuff")


def test_a_missing_key_lists_the_keys_there_are():
    with pytest.raises(ValueError, match=r"no feature 'observation.joints'.*observation.state"):
        load_demos(V30, state_keys=["observation.joints"])


def test_episode_indices_that_do_not_match_their_rows(tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(V30, bad)
    f = bad / "data" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(f)
    ep = t.column("episode_index").to_numpy().copy()
    ep[8] = 2  # a row of episode 1 claims episode 2
    t = t.set_column(t.column_names.index("episode_index"), "episode_index", pa.array(ep))
    pq.write_table(t, f)
    with pytest.raises(ValueError, match=r"episode 1: rows carry episode_index \[2\]"):
        load_demos(bad)


def test_truncated_parquet_is_named(tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(V30, bad)
    f = bad / "data" / "chunk-000" / "file-000.parquet"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(ValueError, match=r"file-000.parquet: not a readable parquet file"):
        load_demos(bad)


def test_a_video_shorter_than_its_episode(tmp_path):
    root = write_v21(tmp_path / "short", video_short_by=2)
    with pytest.raises(ValueError, match="shorter than its episode"):
        load_demos(root, image_keys=["observation.image"])


# -- Minari, with Minari's writer ---------------------------------------------------------
def _minari_dataset(root: Path, dict_obs: bool):
    minari = pytest.importorskip("minari")
    gym = pytest.importorskip("gymnasium")
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rng = np.random.default_rng(0)
    buffers, truth = [], []
    for i, n in enumerate((6, 4)):
        X = rng.normal(size=(n + 1, 3))
        A = rng.normal(size=(n, 2)).astype(np.float32)
        obs = {"observation": X, "goal": np.zeros((n + 1, 2))} if dict_obs else X
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=A,
                rewards=[0.0] * n,
                terminations=[False] * (n - 1) + [True],
                truncations=[False] * n,
            )
        )
        truth.append((X, A))
    box = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)
    obs_space = (
        gym.spaces.Dict({"observation": box, "goal": gym.spaces.Box(-1, 1, (2,), np.float64)})
        if dict_obs
        else box
    )
    name = "gpitest/dict-v0" if dict_obs else "gpitest/box-v0"
    import os

    os.environ["MINARI_DATASETS_PATH"] = str(root)
    minari.create_dataset_from_buffers(
        name,
        buffers,
        observation_space=obs_space,
        action_space=gym.spaces.Box(-5, 5, (2,), np.float32),
    )
    return root / name, truth


@pytest.mark.parametrize("dict_obs", [False, True])
def test_minari_dataset_reads_with_the_last_observation_dropped(tmp_path, monkeypatch, dict_obs):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    path, truth = _minari_dataset(tmp_path, dict_obs)
    d = load_demos(path)
    assert d.format == "minari" and d.n_episodes == 2
    for (X, A), o, a in zip(truth, d.observations, d.actions):
        np.testing.assert_allclose(o, X[:-1])
        np.testing.assert_allclose(a, A)
    if dict_obs:
        d = load_demos(path, state_keys=["observation", "goal"])
        assert d.observations[0].shape[1] == 5
        with pytest.raises(
            ValueError, match=r"no observation key 'nope'; it has \['goal', 'observation'\]"
        ):
            load_demos(path, state_keys=["nope"])


# -- gpi fit --data ------------------------------------------------------------------------
def test_fit_data_target_actions_act_in_the_dataset_units(tmp_path):
    """Target actions: on a demo state the policy returns that demo's target (on the
    curve the attraction is zero; the progression is the demo's own offset)."""
    import gpi
    from gpi.declared import save_declared
    from gpi.fit import fit_from_data

    rng = np.random.default_rng(1)
    eps = []
    for e in range(3):
        x = np.cumsum(rng.normal(size=(30, 2)) * 0.1, axis=0) + 3 * e
        eps.append({"observation.state": x[:-1], "action": x[1:]})  # the next state as target
    root = tmp_path / "lr"
    from gpi.data.lerobot import write_lerobot

    write_lerobot(
        root,
        eps,
        {
            "observation.state": {"dtype": "float32", "shape": [2], "names": ["a", "b"]},
            "action": {"dtype": "float32", "shape": [2], "names": ["a", "b"]},
        },
        fps=10,
    )
    pol = fit_from_data(root, action_kind="target", k=1, projection="sample")
    assert pol.adapter_.actuated.tolist() == [0, 1]
    x = eps[1]["observation.state"][10].astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(pol.act(x), eps[1]["action"][10], atol=1e-5)
    # a LeRobot batch (a dict by the dataset's keys) gives the same action
    np.testing.assert_array_equal(pol.act({"observation.state": x[None]})[0], pol.act(x))
    save_declared(tmp_path / "p.npz", pol)
    back = gpi.load(tmp_path / "p.npz")
    np.testing.assert_array_equal(back.act(x), pol.act(x))


def test_fit_data_needs_actuated_when_sizes_differ_and_names_do_not_match():
    from gpi.fit import fit_from_data

    with pytest.raises(ValueError, match="--actuated"):
        fit_from_data(V30, state_keys=["observation.state"])  # 3-D state, 2-D action "vx, vy"
    pol = fit_from_data(V30, actuated=[0, 1], metric="euclidean:x,y;euclidean:xy:env")
    assert pol.policy_.metric_.terms[1].role == "env" and pol.act(np.zeros(3)).shape == (2,)


def test_cli_fit_data_serves_every_format(tmp_path, monkeypatch):
    from gpi.cli import main

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    minari_path, _ = _minari_dataset(tmp_path, dict_obs=False)
    sources = [(V30, ["--actuated", "0", "1"]), (minari_path, ["--actuated", "0", "1"])]
    if PUSHT_ZARR.exists():
        sources.append((PUSHT_ZARR, ["--actuated", "0", "1", "--action-kind", "target"]))
    for i, (src, extra) in enumerate(sources):
        out = tmp_path / f"p{i}.npz"
        assert main(["fit", "--data", str(src), "--out", str(out), *extra]) == 0
        assert out.is_file()


def test_metric_spec():
    from gpi.metrics import Angle, parse_metric_spec

    m = parse_metric_spec(
        "euclidean:0-1;angle:theta*0.5;euclidean:2,3:env", 5, ["x", "y", "bx", "by", "theta"]
    )
    assert [t.index for t in m.terms] == [(0, 1), (4,), (2, 3)]
    assert isinstance(m.terms[1].metric, Angle) and m.terms[1].weight == 0.5
    assert m.terms[2].role == "env"
    for bad, msg in [
        ("cube:0", "unknown kind"),
        ("euclidean:q", "neither an index"),
        ("euclidean:0*w", "not a number"),
        ("euclidean", "KIND:COORDS"),
    ]:
        with pytest.raises(ValueError, match=msg):
            parse_metric_spec(bad, 5)


# -- gpi data convert ------------------------------------------------------------------------
@pytest.mark.skipif(not PUSHT_ZARR.exists(), reason="needs ../shared/data/pusht")
def test_pusht_zarr_to_lerobot_v3_round_trip(tmp_path):
    import zarr

    from gpi.data.convert import convert_demos

    out = convert_demos(
        PUSHT_ZARR,
        tmp_path / "pusht",
        "lerobot",
        image_key="img",
        max_episodes=2,
        task="Push the T-shaped block onto the T-shaped target.",
    )
    z = zarr.open(str(PUSHT_ZARR), mode="r")
    ends = z["meta/episode_ends"][:2]
    d = load_demos(out, image_keys=["observation.image"])
    assert [len(o) for o in d.observations] == [int(ends[0]), int(ends[1] - ends[0])]
    np.testing.assert_array_equal(np.concatenate(d.observations), z["data/state"][: ends[1]])
    np.testing.assert_array_equal(np.concatenate(d.actions), z["data/action"][: ends[1]])
    assert d.info["feature_names"]["observation.state"][-1] == "block_angle"
    frames = np.concatenate(d.extras["observation.image"]).astype(np.float64)
    err = np.abs(frames - z["data/img"][: ends[1]]).mean()
    assert err < 6.0  # AV1 at LeRobot's settings: lossy, a few grey levels on average
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == int(ends[1])


def test_convert_to_minari_and_robomimic_and_back(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from gpi.data.convert import convert_demos

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_root"))
    src = load_demos(V30)
    m = convert_demos(V30, tmp_path / "tiny-v0", "minari")
    r = convert_demos(V30, tmp_path / "tiny.hdf5", "robomimic")
    for path, fmt in ((m, "minari"), (r, "robomimic")):
        d = load_demos(path, state_keys=["state"] if fmt == "robomimic" else None)
        assert d.format == fmt
        for a, b in zip(src.observations, d.observations):
            np.testing.assert_allclose(a, b, atol=1e-6)
        for a, b in zip(src.actions, d.actions):
            np.testing.assert_allclose(a, b, atol=1e-6)
    with pytest.raises(ValueError, match="exists"):
        convert_demos(V30, tmp_path / "tiny.hdf5", "robomimic")


@pytest.mark.parametrize("to", ["lerobot", "minari", "robomimic"])
def test_conversion_keeps_float64_values_bit_for_bit(tmp_path, monkeypatch, to):
    """Before: LeRobot's state and action and Minari's actions became float32 without
    a word (values moved by up to 1e-8 relative)."""
    pytest.importorskip({"lerobot": "pyarrow", "minari": "minari", "robomimic": "h5py"}[to])
    from gpi.data.convert import convert_demos, lossless_float
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DemoSet

    rng = np.random.default_rng(0)
    obs = [rng.normal(size=(6, 3)), rng.normal(size=(4, 3))]
    act = [rng.normal(size=(6, 2)), rng.normal(size=(4, 2))]
    src = write_gpi_npz(DemoSet(obs, act, "gpi-npz", "x"), tmp_path / "d.npz")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_root"))
    dest = tmp_path / ("conv.hdf5" if to == "robomimic" else "conv-v0")
    out = convert_demos(src, dest, to)
    back = load_demos(out, state_keys=["state"] if to == "robomimic" else None)
    for a, b in zip(obs + act, back.observations + back.actions):
        np.testing.assert_array_equal(a, b)
    # a float32 source stays float32 (LeRobot's PushT layout)
    assert lossless_float([np.float32([[0.1, 2.5]]).astype(np.float64)]) == "float32"
    assert lossless_float([np.array([[0.1]])]) == "float64"


def test_convert_to_gpi_npz_and_options_that_would_be_dropped(tmp_path):
    from gpi.data.convert import convert_demos

    out = convert_demos(V30, tmp_path / "tiny.npz", "gpi-npz")
    back, src = load_demos(out), load_demos(V30)
    assert back.format == "gpi-npz"
    for a, b in zip(src.observations + src.actions, back.observations + back.actions):
        np.testing.assert_array_equal(a, b)
    for to, dest, kw, match in [
        ("minari", "tiny-v0", {"fps": 10}, "--fps: --to minari stores no frame rate"),
        ("robomimic", "t.hdf5", {"task": "push"}, "--task: --to robomimic stores no task"),
        ("minari", "tiny", {}, "NAME-vN"),  # before: a TypeError inside minari
        ("gpi-npz", "t.zarr", {}, "named .npz"),
    ]:
        with pytest.raises(ValueError, match=match):
            convert_demos(V30, tmp_path / dest, to, **kw)
