"""Datasets and files: trust nothing, lose nothing, say what is wrong (issue 28).

Each test here failed on the commit before the fix it names."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from gpi.data import load_demos
from gpi.data.types import DataError

h5py = pytest.importorskip("h5py")


def _robomimic(path, demos: dict[str, dict], env_args="{}", total=None):
    """A robomimic-layout file by hand: demos {name: {"actions": a, "obs/<k>": v}}."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = env_args
        n = 0
        for name, arrays in demos.items():
            g = data.create_group(name)
            for key, v in arrays.items():
                g.create_dataset(key, data=v)
            n += int(np.size(arrays["actions"]) and len(np.atleast_1d(arrays["actions"])))
        data.attrs["total"] = n if total is None else total
    return path


# -- §1 silently wrong -------------------------------------------------------------------
def test_robomimic_obs_with_more_rows_than_actions_is_refused_naming_demo_and_key(tmp_path):
    """Before: obs/state (161, 5) was reshaped to the 115 actions, a (115, 7) state."""
    p = _robomimic(tmp_path / "one.hdf5", {"demo_0": {
        "actions": np.zeros((115, 2)), "obs/state": np.ones((161, 5))}})  # fmt: skip
    with pytest.raises(DataError, match=r"demo_0/obs/state has 161 rows, demo_0/actions 115"):
        load_demos(p, state_keys="state")


def test_robomimic_blames_the_episode_whose_rows_are_wrong(tmp_path):
    """Before: "states have 5 coordinates, episode 0 has 7" for a fault in demo_1."""
    ok = {"actions": np.zeros((20, 2)), "obs/state": np.ones((20, 5))}
    bad = {"actions": np.zeros((20, 2)), "obs/state": np.ones((28, 5))}
    p = _robomimic(tmp_path / "two.hdf5", {"demo_0": ok, "demo_1": bad})
    with pytest.raises(DataError, match=r"demo_1/obs/state has 28 rows"):
        load_demos(p, state_keys="state")


@pytest.mark.parametrize(
    "demos, env_args, match",
    [
        ({"demo_0": {"actions": np.zeros((4, 2)), "obs/state": np.ones((4, 3))}}, "[1, 2]",
         "env_args is a JSON list"),
        ({"demo_0": {"actions": np.float64(3.0), "obs/state": np.ones((4, 3))}}, "{}",
         "demo_0/actions is a scalar"),
        ({"demo_0": {"actions": np.zeros((4, 2)), "obs/state": np.array([b"a"] * 4)}}, "{}",
         "demo_0/obs/state holds"),
    ],
)  # fmt: skip
def test_robomimic_damage_is_one_error_type_naming_the_key(tmp_path, demos, env_args, match):
    """Before: AttributeError, TypeError or a numpy conversion error, a traceback."""
    p = _robomimic(tmp_path / "d.hdf5", demos, env_args=env_args)
    with pytest.raises(DataError, match=match):
        load_demos(p, state_keys="state")


def test_robomimic_data_that_is_a_dataset_is_named(tmp_path):
    p = tmp_path / "flat.hdf5"
    with h5py.File(p, "w") as f:
        f.create_dataset("data", data=np.zeros(3))
        f["data"].attrs["env_args"] = "{}"
    with pytest.raises(DataError, match="data is a Dataset, not a group"):
        load_demos(p, format="robomimic")


def test_every_reader_raises_data_error_for_what_its_libraries_raise(tmp_path):
    """A reader's KeyError / TypeError / OSError becomes the one type, naming the file."""
    from gpi.data.registry import READERS

    p = tmp_path / "x.hdf5"
    p.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)  # an HDF5 signature, then nothing
    for name in ("robomimic", "aloha"):
        with pytest.raises(DataError, match=str(p)):
            READERS[name].read(p)
    j = tmp_path / "lr"
    (j / "meta").mkdir(parents=True)
    (j / "meta" / "info.json").write_text(json.dumps([1, 2]))
    with pytest.raises(DataError, match=str(j)):
        load_demos(j, format="lerobot")


# -- gpi data convert and gpi fit: what they write ---------------------------------------
def _zarr(path, state=None, img=None, ends=(6, 10)):
    from gpi.data.replay import write_replay_buffer

    n = ends[-1]
    data = {"state": np.arange(n * 5, dtype=np.float64).reshape(n, 5) if state is None else state,
            "action": np.ones((n, 2))}  # fmt: skip
    if img is not None:
        data["img"] = img
    return write_replay_buffer(path, data, np.array(ends))


def test_one_nan_pixel_is_refused_not_a_white_video(tmp_path):
    """Before: np.max was NaN, the ×255 scaling skipped, every frame written white."""
    pytest.importorskip("av")
    from gpi.data.convert import convert_demos

    img = np.full((10, 8, 8, 3), 0.5, np.float32)
    img[7, 2, 3, 1] = np.nan
    src = _zarr(tmp_path / "d.zarr", img=img)
    with pytest.raises(DataError, match=r"episode 1: frame 1 has non-finite pixels"):
        convert_demos(src, tmp_path / "out", "lerobot", image_key="img")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("to, dest", [("lerobot", "out"), ("robomimic", "out.hdf5")])
def test_nan_states_are_refused_by_the_writers(tmp_path, to, dest):
    from gpi.data.convert import convert_demos

    state = np.zeros((10, 5))
    state[8, 2] = np.nan
    src = _zarr(tmp_path / "d.zarr", state=state)
    with pytest.raises(DataError, match=r"episode 1: non-finite state at step 2"):
        convert_demos(src, tmp_path / dest, to)


@pytest.mark.parametrize(
    "args, match",
    [
        (["--to", "lerobot", "--fps", "0"], r"--fps: expected a rate > 0, got 0"),
        (["--to", "lerobot", "--fps", "-5"], r"--fps: expected a rate > 0, got -5"),
        (["--to", "minari", "--image-key", "img"], r"--image-key: --to minari writes"),
        (["--to", "robomimic"], r"a robomimic file is named \.hdf5"),
    ],
)
def test_convert_options_that_would_write_wrong_data_are_refused(tmp_path, capsys, args, match):
    """Before: fps 0 became 10, −5 wrote negative timestamps, --image-key was dropped
    for minari, a robomimic file could be named anything."""
    from gpi.cli import main

    src = _zarr(tmp_path / "d.zarr")
    assert main(["data", "convert", str(src), str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0]), err
    assert not (tmp_path / "out").exists()


def test_convert_to_a_relative_minari_destination_and_records_the_source_name(
    tmp_path, monkeypatch
):
    """Before: a relative DEST (the README's own command) was joined twice and failed;
    the description recorded the absolute path of the source."""
    pytest.importorskip("minari")
    from gpi.data.convert import convert_demos

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_root"))
    src = _zarr(tmp_path / "d.zarr")
    out = convert_demos("d.zarr", Path("out") / "tiny-v0", "minari")
    assert out == tmp_path / "out" / "tiny-v0" and out.is_dir()
    d = load_demos(out)
    assert d.n_episodes == 2
    meta = json.loads((out / "data" / "metadata.json").read_text())
    assert "d.zarr" in meta["description"] and str(tmp_path) not in meta["description"]
    r = convert_demos(src, tmp_path / "r.hdf5", "robomimic")
    with h5py.File(r) as f:
        assert str(tmp_path) not in f["data"].attrs["env_args"]


def test_a_converted_lerobot_folder_is_readable_by_others(tmp_path):
    """Before: drwx------ (mkdtemp's mode kept by the rename)."""
    import os
    import stat

    from gpi.data.convert import convert_demos

    old = os.umask(0o022)
    try:
        out = convert_demos(_zarr(tmp_path / "d.zarr"), tmp_path / "lr", "lerobot")
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o755


def test_outputs_are_checked_before_the_work(tmp_path, capsys):
    """fit and convert, as eval does: the input as the output, a dangling symlink, a
    parent that is a file; one line, nothing written (before: `fit --out` the input
    replaced the demonstrations with a policy)."""
    from gpi.cli import main
    from gpi.data.gpi_npz import write_gpi_npz

    demos = load_demos(_zarr(tmp_path / "d.zarr"))
    npz = write_gpi_npz(demos, tmp_path / "d.npz")
    before = npz.read_bytes()
    assert main(["fit", "--data", str(npz), "--out", str(npz)]) == 2
    assert "the same file" in capsys.readouterr().err
    assert npz.read_bytes() == before
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    (tmp_path / "file").write_text("x")
    for dest, match in ((tmp_path / "link", "does not exist"),
                        (tmp_path / "file" / "out", "is a file, not a folder")):  # fmt: skip
        assert main(["data", "convert", str(npz), str(dest), "--to", "lerobot"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err
        assert main(["fit", "--data", str(npz), "--out", str(dest)]) == 2
        assert match in capsys.readouterr().err


def test_one_list_of_format_names_serves_fit_and_convert():
    from gpi.cli import build_parser
    from gpi.data.registry import READERS, format_names

    names = format_names()
    assert "aloha" in names and set(READERS) <= set(names) and {"zarr", "npz"} <= set(names)
    p = build_parser()
    for argv in (["fit", "--format", "aloha"], ["data", "convert", "a", "b", "--to", "lerobot",
                                                "--format", "aloha"]):  # fmt: skip
        assert p.parse_args(argv).format == "aloha"


def test_fit_and_act_refuse_complex_input():
    """Before: the imaginary part was dropped (numpy's cast, a warning at most)."""
    from gpi import GPIPolicy

    states = [np.c_[np.linspace(0, 1, 10), np.zeros(10)]]
    actions = [np.ones((10, 2)) * 0.1]
    with pytest.raises(ValueError, match="complex"):
        GPIPolicy().fit([states[0] + 1j], actions)
    p = GPIPolicy().fit(states, actions)
    for bad in (np.array([0.5, 1j]), np.array([[0.5, 0.0 + 0j]])):
        with pytest.raises(ValueError, match="complex"):
            p.act(bad) if bad.ndim == 1 else p.act_batch(bad)


def test_an_unbounded_episode_count_is_refused_before_anything_runs():
    """Before: --seed 100000 --episodes 1000000000000 materialised the seeds (2.6 GB
    after 10 s, growing)."""
    from gpi.eval.protocols import MAX_EPISODES, resolve_seeds
    from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

    with pytest.raises(ValueError, match="more than one run holds"):
        resolve_seeds(PUSHT_PROTOCOLS, None, seed=100000, episodes=10**12)
    rng = resolve_seeds(PUSHT_PROTOCOLS, None, seed=0, episodes=MAX_EPISODES)[1]
    assert rng == (0, MAX_EPISODES)


def test_sigterm_during_convert_leaves_no_staged_folder(tmp_path):
    """Before: SIGTERM killed the process with its hidden `.DEST.xxxx` folder left."""
    import signal
    import subprocess
    import sys
    import time

    src = _zarr(tmp_path / "d.zarr", img=np.zeros((4000, 96, 96, 3), np.uint8), ends=(2000, 4000))
    pytest.importorskip("av")
    proc = subprocess.Popen([sys.executable, "-m", "gpi.cli", "data", "convert", str(src),
                             str(tmp_path / "out"), "--to", "lerobot", "--image-key", "img"],
                            stderr=subprocess.PIPE)  # fmt: skip
    deadline = time.time() + 60
    while not list(tmp_path.glob(".out.*")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert list(tmp_path.glob(".out.*")), "the staged folder never appeared"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60) == 128 + signal.SIGTERM
    assert not list(tmp_path.glob(".out.*")) and not (tmp_path / "out").exists()


# -- LeRobot: the metadata compared with the data ----------------------------------------
def _lerobot_copies(tmp_path):
    import shutil

    from test_formats import V30, write_v21

    v3 = tmp_path / "v3"
    shutil.copytree(V30, v3)
    return v3, write_v21(tmp_path / "v21")


def _edit_json(path, edit):
    obj = json.loads(path.read_text())
    edit(obj)
    path.write_text(json.dumps(obj))


@pytest.mark.parametrize(
    "damage, match",
    [
        ("v21_cut", r"info.json says 3 episodes, meta/episodes.jsonl lists 2"),
        ("v21_twice", r"episode\(s\) \[1\] listed more than once"),
        ("v21_line_list", r"line 1: not an object with an episode_index"),
        ("v3_total", r"info.json says 4 episodes, meta/episodes lists 3"),
        ("v3_frames", r"says 22 frames, the episodes in meta/episodes hold 21"),
        ("v3_shape", r"observation.state has 3 values a row, meta/info.json's shape \[4\]"),
        ("v3_template", r"data_path .* has a field this layout does not give"),
        ("v3_info_list", r"info.json: a JSON list, not an object"),
    ],
)
def test_lerobot_metadata_is_compared_with_the_data(tmp_path, damage, match):
    """Before: a cut episodes.jsonl read 2 of 3 episodes without a word, an episode
    listed twice was read twice, a feature's shape was never compared with its column,
    and a template field or a list where an object goes ended in a traceback."""
    pytest.importorskip("pyarrow")
    v3, v21 = _lerobot_copies(tmp_path)
    eps = v21 / "meta" / "episodes.jsonl"
    lines = eps.read_text().splitlines()
    info3 = v3 / "meta" / "info.json"
    if damage == "v21_cut":
        eps.write_text("\n".join(lines[:2]) + "\n")
    elif damage == "v21_twice":
        eps.write_text("\n".join([*lines, lines[1]]) + "\n")
        _edit_json(v21 / "meta" / "info.json", lambda i: i.update(total_episodes=4))
    elif damage == "v21_line_list":
        eps.write_text("\n".join(["[1, 2]", *lines[1:]]) + "\n")
    elif damage == "v3_total":
        _edit_json(info3, lambda i: i.update(total_episodes=4))
    elif damage == "v3_frames":
        _edit_json(info3, lambda i: i.update(total_frames=22))
    elif damage == "v3_shape":
        _edit_json(info3, lambda i: i["features"]["observation.state"].update(shape=[4]))
    elif damage == "v3_template":
        _edit_json(info3, lambda i: i.update(data_path="data/{chunk_index}/{colour}.parquet"))
    elif damage == "v3_info_list":
        info3.write_text("[1, 2]")
    root = v21 if damage.startswith("v21") else v3
    with pytest.raises(DataError, match=match):
        load_demos(root, format="lerobot")
    if damage.startswith("v3"):
        return
    assert load_demos(_lerobot_copies(tmp_path / "again")[1]).n_episodes == 3  # intact: reads


# -- policy files: what acts is what the file says ----------------------------------------
def _edit_npz_header(path, edit):
    """Rewrite a gpi npz with its JSON header edited (its SHA-256 left as it was)."""
    from gpi.io import _META_KEY

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays[_META_KEY].tobytes().decode())
    edit(meta)
    arrays[_META_KEY] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(path, **arrays)


def test_an_edited_policy_file_is_refused(tmp_path):
    """Before: a header edited to k = 0 or actuated [1, 0] loaded, the edit reported
    or acting silently (x and y targets swapped)."""
    import gpi
    from gpi import GPIPolicy
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.declared import save_declared
    from gpi.fit import fit_from_data

    demos = load_demos(_zarr(tmp_path / "d.zarr"))
    src = write_gpi_npz(demos, tmp_path / "d.npz")
    save_declared(tmp_path / "p.npz", fit_from_data(src, action_kind="target", actuated=[0, 1]))
    gpi.load(tmp_path / "p.npz")  # intact: loads
    for edit in (lambda m: m["params"].update(k=50),
                 lambda m: m["metadata"]["spec"]["action"].update(drives=["x2-4"]),
                 lambda m: m["metadata"]["widths"].update({"x0-1": 9})):  # fmt: skip
        bad = tmp_path / "bad.npz"
        bad.write_bytes((tmp_path / "p.npz").read_bytes())
        _edit_npz_header(bad, edit)
        with pytest.raises(ValueError, match="edited or damaged"):
            gpi.load(bad)
    arr = tmp_path / "arr.npz"  # a flipped payload value: detected too
    with np.load(tmp_path / "p.npz") as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["states"][3, 1] += 1.0
    np.savez(arr, **arrays)
    with pytest.raises(ValueError, match="edited or damaged"):
        GPIPolicy.load(arr)


def test_a_declaration_that_disagrees_with_the_fit_is_refused(tmp_path):
    """The adapter adds the state's driven coordinates to target actions by the
    declaration: one whose parts put them elsewhere than the fitted demos' actuated map
    (re-saved with a valid checksum) is refused, naming the field."""
    import gpi
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.declared import save_declared
    from gpi.fit import fit_from_data

    demos = load_demos(_zarr(tmp_path / "d.zarr"))
    ctl = fit_from_data(write_gpi_npz(demos, tmp_path / "d.npz"), action_kind="target",
                        actuated=[0, 1])  # fmt: skip
    meta = ctl.policy_.metadata_
    meta["spec"]["state"] = meta["spec"]["state"][::-1]  # the driven part now comes second
    save_declared(tmp_path / "p.npz", ctl)
    with pytest.raises(ValueError, match="field 'spec'"):
        gpi.load(tmp_path / "p.npz")


@pytest.mark.parametrize("fmt", ["gpi-npz", "minari"])
def test_policies_fitted_on_npz_and_minari_store_real_state_keys(tmp_path, monkeypatch, fmt):
    """Before: [None], so the LeRobot plugin's select_action failed ("batch: no [None]")."""
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.fit import fit_from_data

    demos = load_demos(_zarr(tmp_path / "d.zarr"))
    src = write_gpi_npz(demos, tmp_path / "d.npz")
    if fmt == "minari":
        pytest.importorskip("minari")
        from gpi.data.convert import convert_demos

        monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
        src = convert_demos(src, tmp_path / "tiny-v0", "minari")
    keys = fit_from_data(src, actuated=[0, 1]).adapter_.spec.state_keys
    assert keys == (["observations"] if fmt == "gpi-npz" else ["observation"]), keys


def test_policy_file_options_apply_or_are_refused(tmp_path, capsys):
    """Before: --policy-file ignored every policy option (--k 1 --horizon 8 ran with
    k 3, horizon 1) and --data. Now k, β, λ and the runtime's options apply and are
    recorded; the fit's own (frame, weights, --data, --preset) are refused."""
    from gpi.cli import main

    pf = tmp_path / "p.npz"
    assert main(["fit", "pusht", "--out", str(pf)]) == 0
    out = tmp_path / "r.json"
    argv = ["eval", "pusht", "--policy-file", str(pf), "--seeds", "100000:100001", "--quiet"]
    assert main([*argv, "--k", "1", "--horizon", "8", "--out", str(out)]) == 0
    policy = json.loads(out.read_text())["policy"]
    gpi = policy["config"]["gpi"]
    assert gpi["k"] == 1 and gpi["runtime"]["horizon"] == 8, gpi
    assert policy["params"]["k"] == 1  # the fitted policy's own, not only the record
    capsys.readouterr()
    for extra in (["--frame", "world"], ["--w-block", "2"], ["--data", "x.zarr"]):
        assert main([*argv, *extra]) == 2
        err = capsys.readouterr().err
        assert "fixed by the fit" in err and extra[0] in err, err


def test_keypoints_that_are_not_the_T_are_refused():
    """Before: all-zero or random keypoints gave an action (a made-up block pose)."""
    pytest.importorskip("gym_pusht")
    from gpi.tasks.pusht.lerobot import PushTFromLeRobot, block_pose_from_keypoints

    rng = np.random.default_rng(0)
    adapter = PushTFromLeRobot()
    for kp in (np.zeros((1, 16), np.float32), rng.uniform(0, 512, (1, 16)).astype(np.float32)):
        batch = {"observation.state": np.full((1, 2), 256.0, np.float32),
                 "observation.environment_state": kp}  # fmt: skip
        with pytest.raises(ValueError, match=r"row 0 is not the body's 8 keypoints"):
            adapter.act(batch)
    from gpi.tasks.pusht.lerobot import tee_keypoints_local

    L = tee_keypoints_local()
    c, s = np.cos(0.7), np.sin(0.7)
    exact = (L @ np.array([[c, s], [-s, c]]) + [200.0, 300.0]).astype(np.float32).ravel()
    np.testing.assert_allclose(block_pose_from_keypoints(exact), [200, 300, 0.7], atol=1e-3)


def test_a_ray_address_with_nothing_listening_is_named_within_seconds(capsys):
    """Before: with token auth off it hung past 60 s; with it on, the message was about
    tokens."""
    import time

    pytest.importorskip("ray")
    from gpi.cli import main

    t0 = time.perf_counter()
    code = main(["eval", "pusht", "--seeds", "100000:100001", "--executor", "ray",
                 "--address", "127.0.0.1:1", "--quiet"])  # fmt: skip
    assert code == 2 and time.perf_counter() - t0 < 30
    err = capsys.readouterr().err
    assert "nothing answered at 127.0.0.1:1" in err and len(err.strip().splitlines()) == 1


# -- ALOHA episode folders ---------------------------------------------------------------
def _aloha_folder(root, n=3, T=12, joints=14):
    from gpi.data.aloha import write_aloha_episode

    root.mkdir()
    for i in range(n):
        q = np.arange(T * joints, dtype=np.float64).reshape(T, joints) / 100 + i
        write_aloha_episode(root / f"episode_{i}.hdf5", q, q + 0.01)
    return root


@pytest.mark.parametrize(
    "damage, match",
    [
        ("truncated", r"episode_0.hdf5: damaged or unreadable ALOHA episode"),
        ("not_hdf5", r"episode_0.hdf5: damaged or unreadable ALOHA episode"),
        ("string_qpos", r"episode_1.hdf5: observations/qpos holds"),
        ("scalar_qpos", r"episode_1.hdf5: observations/qpos is a scalar"),
        ("ten_joints", r"episode_2.hdf5: 10 state and 10 action values a step, episode_0"),
        ("short_action", r"episode_1.hdf5: observations/qpos has 12 rows, action 7"),
    ],
)
def test_aloha_damage_names_the_episode_file(tmp_path, damage, match):
    """Before: h5py's OSError, a TypeError or an IndexError, naming the folder or
    nothing (a broken first episode read as "not an ALOHA folder")."""
    from gpi.data.aloha import read_aloha

    root = _aloha_folder(tmp_path / "aloha")
    if damage in ("truncated", "not_hdf5"):
        f = root / "episode_0.hdf5"
        f.write_bytes(f.read_bytes()[:300] if damage == "truncated" else b"hello")
    elif damage in ("string_qpos", "scalar_qpos", "short_action"):
        with h5py.File(root / "episode_1.hdf5", "r+") as f:
            if damage == "short_action":
                a = f["action"][:7]
                del f["action"]
                f["action"] = a
            else:
                del f["observations/qpos"]
                f["observations/qpos"] = np.array([b"x"] * 12) if damage == "string_qpos" else 3.0
    else:
        from gpi.data.aloha import write_aloha_episode

        q = np.zeros((12, 10))
        (root / "episode_2.hdf5").unlink()
        write_aloha_episode(root / "episode_2.hdf5", q, q)
    with pytest.raises(DataError, match=match):
        read_aloha(root)
    with pytest.raises(DataError, match=match):  # detected as ALOHA, named by the reader
        load_demos(root)


@pytest.mark.parametrize("damage", ["truncated", "no_actions", "more_listed"])
def test_minari_damage_is_one_error_naming_the_episode(tmp_path, monkeypatch, damage):
    """Before: h5py's OSError or minari's KeyError, a traceback."""
    pytest.importorskip("minari")
    from gpi.data.convert import convert_demos

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    out = convert_demos(_zarr(tmp_path / "d.zarr"), tmp_path / "tiny-v0", "minari")
    main_data = out / "data" / "main_data.hdf5"
    if damage == "truncated":
        main_data.write_bytes(main_data.read_bytes()[:2000])
    elif damage == "no_actions":
        with h5py.File(main_data, "r+") as f:
            del f["episode_1/actions"]
    else:
        _edit_json(out / "data" / "metadata.json", lambda m: m.update(total_episodes=5))
    with pytest.raises(DataError, match=str(out)):
        load_demos(out)


def test_a_damaged_zarr_chunk_is_one_line(tmp_path):
    """Before: the right line, then up to 450 lines of asyncio noise from zarr's loop."""
    import subprocess
    import sys

    src = _zarr(tmp_path / "d.zarr", ends=(300, 600))
    chunk = src / "data" / "state" / "0.0"
    b = bytearray(chunk.read_bytes())
    for i in range(20, len(b), 7):
        b[i] ^= 0x5A
    chunk.write_bytes(bytes(b))
    for _ in range(3):  # the noise came on some runs only
        argv = [sys.executable, "-m", "gpi.cli", "fit", "--data", str(src), "--out",
                str(tmp_path / "p.npz")]  # fmt: skip
        r = subprocess.run(argv, capture_output=True, text=True)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "a chunk is damaged" in lines[0], r.stderr[-2000:]


def test_messages_say_what_the_user_gave(tmp_path, capsys):
    """--w-agent -1 as typed (was the scaled -0.00195); a text file named .npz is 'not
    an npz file' (was 'pickled data'); an overflowing distance is named."""
    from gpi import GPIPolicy
    from gpi.cli import main

    assert main(["eval", "pusht", "--w-agent", "-1", "--seeds", "100000:100001"]) == 2
    assert "w_agent: expected a finite weight > 0, got -1.0" in capsys.readouterr().err
    (tmp_path / "x.npz").write_text("hello")
    assert main(["fit", "--data", str(tmp_path / "x.npz"), "--out", str(tmp_path / "p")]) == 2
    assert "not an npz file" in capsys.readouterr().err
    p = GPIPolicy().fit([np.c_[np.linspace(0, 1, 5), np.zeros(5)]], [np.ones((5, 2))])
    with pytest.raises(ValueError, match="the distance overflows"):
        p.act(np.array([1e300, 1e300]))


def test_a_lerobot_column_of_text_names_the_file_and_column(tmp_path):
    """Before: "could not convert string to float: 'hello'", no file, no column."""
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    _, v21 = _lerobot_copies(tmp_path)
    f = sorted((v21 / "data").rglob("*.parquet"))[0]
    t = pq.read_table(f)
    i = t.column_names.index("action")
    t = t.set_column(i, "action", pa.array([["hello", "x"]] * t.num_rows))
    pq.write_table(t, f)
    with pytest.raises(DataError, match=rf"{f.name}: episode 0: column 'action' holds"):
        load_demos(v21)


def test_an_interrupted_copy_leaves_the_old_file(tmp_path, monkeypatch):
    """The plugin's save_pretrained copies policy.npz with gpi.io.atomic_copy (before:
    shutil.copyfile, which an interruption leaves half written)."""
    import shutil

    from gpi.io import atomic_copy

    src, dest = tmp_path / "new.npz", tmp_path / "policy.npz"
    src.write_bytes(b"n" * 100_000)
    dest.write_bytes(b"old")

    def broken(f, out, *a, **k):
        out.write(b"n" * 10)
        raise KeyboardInterrupt

    monkeypatch.setattr(shutil, "copyfileobj", broken)
    with pytest.raises(KeyboardInterrupt):
        atomic_copy(src, dest)
    assert dest.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == [
        "new.npz", "policy.npz"]  # fmt: skip
    monkeypatch.undo()
    atomic_copy(src, dest)
    assert dest.read_bytes() == src.read_bytes()


@pytest.mark.parametrize("version", ["v3", "v21"])
def test_lerobot_rows_out_of_order_are_refused(tmp_path, version):
    """Before: rows whose frame_index runs out of order were read as they lay (a demo
    partly played backwards)."""
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    root = dict(zip(("v3", "v21"), _lerobot_copies(tmp_path)))[version]
    f = sorted((root / "data").rglob("*.parquet"))[0]
    import pyarrow as pa

    t = pq.read_table(f)
    fi = t.column("frame_index").to_pylist()
    fi[1], fi[2] = fi[2], fi[1]  # the first episode's frames 1 and 2 swapped in order
    t = t.set_column(t.column_names.index("frame_index"), "frame_index",
                     pa.array(fi, t.schema.field("frame_index").type))  # fmt: skip
    pq.write_table(t, f)
    with pytest.raises(DataError, match=r"episode 0: frame_index is not 0\.\.\d+ in row order"):
        load_demos(root)


def test_lerobot_timestamps_that_do_not_increase_are_refused(tmp_path):
    """Before: rows reversed with frame_index rewritten 0..T-1 (or absent) were read,
    and their timestamps picked the video frames backwards."""
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    v3, _ = _lerobot_copies(tmp_path)
    f = sorted((v3 / "data").rglob("*.parquet"))[0]
    t = pq.read_table(f)
    ts = t.column("timestamp").to_pylist()
    ts[1], ts[2] = ts[2], ts[1]
    t = t.set_column(t.column_names.index("timestamp"), "timestamp",
                     pa.array(ts, t.schema.field("timestamp").type))  # fmt: skip
    pq.write_table(t, f)
    with pytest.raises(DataError, match="episode 0: timestamp does not increase at row 2"):
        load_demos(v3)


def test_an_output_that_is_a_symlink_is_written_through(tmp_path):
    from gpi.io import write_json

    target = tmp_path / "real.json"
    target.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, {"a": 1})
    assert link.is_symlink() and '"a": 1' in target.read_text()
