"""One entry for demonstrations: `gpi.data.load_demos` and its registry of readers."""

import numpy as np
import pytest

from gpi.data import READERS, DemoSet, load_demos, register_reader
from gpi.data.pusht import load_pusht_lowdim

SHARED = __import__("pathlib").Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def test_auto_reads_the_replay_buffer_and_matches_the_embedded_copy(shared_zarr):
    d = load_demos(shared_zarr)
    assert d.format == "dp-zarr" and d.n_episodes == 206 and d.n_steps == 25650
    states, actions = load_pusht_lowdim()  # the embedded npz, through the same entry
    assert all(np.array_equal(a, b) for a, b in zip(d.observations, states))
    assert all(np.array_equal(a, b) for a, b in zip(d.actions, actions))
    with_img = load_demos(shared_zarr, extra_keys=("n_contacts",))
    assert with_img.extras["n_contacts"][3].shape == (len(d.observations[3]), 1)


def test_auto_reads_the_human_adroit_layout():
    path = SHARED / "adroit" / "door_human_demos.npz"
    if not path.exists():
        pytest.skip("no shared Adroit data")
    d = load_demos(path)
    assert d.format == "episodes-npz" and d.n_episodes == 25
    assert d.observations[0].shape[1] == 39 and d.actions[0].shape[1] == 28
    assert len(d.extras["rewards"][0]) == len(d.observations[0])


def test_gpi_npz_round_trip_and_per_episode_info(tmp_path):
    from gpi.io import write_npz

    obs = [np.arange(6.0).reshape(3, 2), np.arange(8.0).reshape(4, 2)]
    write_npz(
        tmp_path / "d.npz",
        {
            "states": np.concatenate(obs),
            "actions": np.concatenate(obs)[:, :1],
            "episode_ends": np.array([3, 7]),
            "goals": np.array([[1.0, 2.0], [3.0, 4.0]]),
        },
        {"task": "toy"},
    )
    d = load_demos(tmp_path / "d.npz")
    assert d.format == "gpi-npz" and d.info["task"] == "toy"
    assert np.array_equal(d.observations[1], obs[1]) and d.info["goals"].shape == (2, 2)


def test_errors_name_the_path_and_the_formats(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_demos(tmp_path / "missing.npz")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(ValueError, match="no demonstration reader recognises it"):
        load_demos(tmp_path / "x.txt")
    with pytest.raises(ValueError, match=r"format: expected one of \['auto'"):
        load_demos(tmp_path / "x.txt", format="csv")


def test_a_new_format_registers_its_reader_and_nothing_else(tmp_path):
    def detect(p):
        return p.suffix == ".toy"

    def read(p):
        rows = np.loadtxt(p, ndmin=2)
        return DemoSet([rows[:, :2]], [rows[:, 2:]], "toy", str(p))

    register_reader("toy", detect, read)
    try:
        (tmp_path / "a.toy").write_text("0 0 1\n1 1 1\n")
        d = load_demos(tmp_path / "a.toy")
        assert d.format == "toy" and d.observations[0].shape == (2, 2)
    finally:
        READERS.pop("toy")
