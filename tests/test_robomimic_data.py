"""robomimic's HDF5 layout: gpi's writer and the one reader (through load_demos), the
checks that refuse bad or robosuite-1.4 files, and the atomic download."""

import json

import numpy as np
import pytest

from gpi.cli import main
from gpi.data import load_demos
from gpi.data.robomimic import (
    RobomimicError,
    download_robomimic,
    robomimic_url,
    verify_robomimic,
    write_robomimic,
)

h5py = pytest.importorskip("h5py")


def _episodes(rng, n=10, T=12, obj=10):
    eps = []
    for i in range(n):
        obs = {
            "robot0_eef_pos": rng.normal(size=(T, 3)),
            "robot0_eef_quat": rng.normal(size=(T, 4)),
            "robot0_gripper_qpos": rng.normal(size=(T, 2)),
            "object": rng.normal(size=(T, obj)),
        }
        eps.append({
            "actions": rng.uniform(-1, 1, (T, 7)), "states": rng.normal(size=(T, 32)),
            "rewards": np.r_[np.zeros(T - 1), 1.0], "dones": np.r_[np.zeros(T - 1), 1],
            "obs": obs, "next_obs": {k: np.roll(v, -1, 0) for k, v in obs.items()},
            "model_file": f"<mujoco model='{i}'/>",
        })  # fmt: skip
    return eps


ENV_ARGS = {"env_name": "Lift", "type": 1, "env_version": "1.5.2",
            "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}  # fmt: skip


def test_written_file_reads_back_through_load_demos(tmp_path, rng):
    eps = _episodes(rng)
    path = write_robomimic(tmp_path / "lift.hdf5", eps, ENV_ARGS, attrs={"gpi": {"seeds": [1, 2]}})
    demos = load_demos(path)  # format detected
    assert demos.format == "robomimic" and demos.n_episodes == 10
    assert demos.observations[0].shape == (12, 3 + 4 + 2 + 10)
    np.testing.assert_array_equal(demos.observations[3][:, :3], eps[3]["obs"]["robot0_eef_pos"])
    np.testing.assert_array_equal(demos.actions[3], eps[3]["actions"])
    assert demos.info["obs_dims"] == [3, 4, 2, 10] and demos.info["env_args"] == ENV_ARGS
    assert demos.info["model_files"][3] == "<mujoco model='3'/>"
    assert demos.info["gpi"] == {"seeds": [1, 2]}
    masks = demos.info["masks"]
    assert len(masks["valid"]) == 1 and len(masks["train"]) == 9
    assert set(masks["train"]) | set(masks["valid"]) == {f"demo_{i}" for i in range(10)}
    train = load_demos(path, filter_key="train")
    assert train.n_episodes == 9 and train.info["demos"] == masks["train"]
    # robomimic's own layout, as its tools read it
    with h5py.File(path, "r") as f:
        assert f["data"].attrs["total"] == 120
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "Lift"
        assert f["data/demo_0"].attrs["num_samples"] == 12
        assert f["data/demo_0/next_obs/object"].shape == (12, 10)


def test_demos_are_read_in_numeric_order(tmp_path, rng):
    eps = _episodes(rng, n=12)
    path = write_robomimic(tmp_path / "x.hdf5", eps, ENV_ARGS)
    demos = load_demos(path, format="robomimic")
    assert demos.info["demos"][:3] == ["demo_0", "demo_1", "demo_2"]
    np.testing.assert_array_equal(demos.actions[10], eps[10]["actions"])


def test_reader_names_what_is_wrong(tmp_path, rng):
    path = write_robomimic(tmp_path / "x.hdf5", _episodes(rng, n=3), ENV_ARGS)
    with pytest.raises(RobomimicError, match=r"has no \['cube_pos'\]; it has \["):
        load_demos(path, obs_keys=("robot0_eef_pos", "cube_pos"))
    with pytest.raises(RobomimicError, match="no mask 'test'"):
        load_demos(path, filter_key="test")
    with h5py.File(path, "a") as f:
        f["data"].attrs["total"] = 999
    with pytest.raises(RobomimicError, match="total says 999"):
        load_demos(path)
    bad = _episodes(rng, n=2)
    bad[1]["states"] = bad[1]["states"][:5]
    with pytest.raises(RobomimicError, match="episode 1: states has 5 rows"):
        write_robomimic(tmp_path / "bad.hdf5", bad, ENV_ARGS)
    assert not (tmp_path / "bad.hdf5").exists()


def test_robosuite_14_files_are_refused(tmp_path, rng):
    old = write_robomimic(tmp_path / "old.hdf5", _episodes(rng, n=2),
                          {**ENV_ARGS, "env_version": "1.4.1"})  # fmt: skip
    with pytest.raises(RobomimicError, match="robosuite 1.4.1 .* use the v1.5 files"):
        verify_robomimic(old)
    assert verify_robomimic(write_robomimic(tmp_path / "new.hdf5", _episodes(rng, n=2),
                                            ENV_ARGS))["env_name"] == "Lift"  # fmt: skip


def test_download_installs_a_verified_copy_atomically(tmp_path, rng, capsys):
    assert robomimic_url("square", "mh").endswith("/v1.5/square/mh/low_dim_v15.hdf5")
    src = write_robomimic(tmp_path / "src.hdf5", _episodes(rng, n=4), ENV_ARGS)
    dest = tmp_path / "data"
    args = ["data", "download", "robomimic", "--task", "lift", "--source", str(src),
            "--dest", str(dest), "--quiet"]  # fmt: skip
    assert main(args) == 0
    final = dest / "robomimic" / "lift" / "ph" / "low_dim_v15.hdf5"
    assert load_demos(final).n_episodes == 4
    before = final.read_bytes()
    # a robosuite 1.4 file, a file of another task, a broken file: refused, copy kept
    old = write_robomimic(tmp_path / "old.hdf5", _episodes(rng, n=2),
                          {**ENV_ARGS, "env_version": "1.4.1"})  # fmt: skip
    can = write_robomimic(tmp_path / "can.hdf5", _episodes(rng, n=2),
                          {**ENV_ARGS, "env_name": "PickPlaceCan"})  # fmt: skip
    broken = tmp_path / "broken.hdf5"
    broken.write_bytes(b"not hdf5")
    for bad, why in (
        (old, "robosuite 1.4.1"),
        (can, "expected 'Lift'"),
        (broken, "not a readable"),
    ):
        args[6] = str(bad)
        assert main(args) == 2
        assert why in capsys.readouterr().err
        assert final.read_bytes() == before
    assert sorted(p.name for p in final.parent.iterdir()) == ["low_dim_v15.hdf5"]
    with pytest.raises(ConnectionError, match="download failed"):
        download_robomimic("lift", dest=tmp_path / "d2", source="http://127.0.0.1:9/x.hdf5",
                           quiet=True)  # fmt: skip


def test_square_failure_causes_are_read_from_the_nut_and_the_peg():
    """The classes `python -m gpi.tasks.robomimic.failures` counts."""
    from gpi.tasks.robomimic.failures import _cause

    peg, z0 = np.array([0.2, 0.1, 0.85]), 0.83
    assert _cause(False, np.array([0.0, 0.0, z0]), peg, np.zeros(3), z0) == "nut never lifted"
    on_top = np.array([0.205, 0.1, z0 + 0.05])
    assert _cause(True, on_top, peg, np.array([0.3, 0.3, 1.2]), z0).startswith("nut on the peg")
    held = np.array([0.0, 0.0, z0 + 0.1])
    assert _cause(True, held, peg, held + 0.02, z0) == "nut held, not over the peg"
    assert _cause(True, np.array([0.0, 0.0, z0]), peg, np.ones(3), z0).startswith("nut dropped")
