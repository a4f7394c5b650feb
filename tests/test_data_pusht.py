import shutil
import zipfile

import numpy as np
import pytest
import zarr

from gpi.cli import main
from gpi.data.paths import default_data_dir
from gpi.data.pusht import (
    LOWDIM_SHA256,
    PushTDataMissing,
    download_pusht,
    load_pusht_lowdim,
    pusht_zarr_path,
)
from gpi.data.replay import ReplayBufferError, lowdim_sha256, read_replay_buffer


def same_files(a, b) -> bool:
    """Whether folders a and b hold the same files, byte for byte (a download's copy is
    its source's bytes; cheaper than `verify_pusht`, which decompresses every image)."""
    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return fa == fb and all((a / f).read_bytes() == (b / f).read_bytes() for f in fa)


def good_copy(dest, shared_zarr):
    """What an earlier successful `download_pusht(dest=dest)` left: the verified copy."""
    final = dest / "pusht" / "pusht_cchi_v7_replay.zarr"
    shutil.copytree(shared_zarr, final)
    return final


def small_store(path, n=10, ends=(4, 10), action_len=None, drop=None):
    """A tiny replay buffer in DP's layout (zarr format 2)."""
    g = zarr.open_group(str(path), mode="w", zarr_format=2)
    data = {
        "state": np.arange(n * 5, dtype=np.float32).reshape(n, 5),
        "action": np.ones((action_len or n, 2), np.float32),
    }
    for k, v in data.items():
        if k != drop:
            g.create_array(f"data/{k}", data=v)
    if drop != "episode_ends":
        g.create_array("meta/episode_ends", data=np.asarray(ends, np.int64))
    return path


def test_reads_the_real_demonstrations(shared_zarr):
    buf = read_replay_buffer(shared_zarr)
    assert buf.n_episodes == 206 and buf.n_steps == 25650
    assert buf.data["state"].shape == (25650, 5) and buf.data["action"].shape == (25650, 2)
    assert sum(len(e) for e in buf.episodes("state")) == 25650


def test_embedded_demos_are_the_published_arrays(shared_zarr):
    states, actions = load_pusht_lowdim()
    assert len(states) == 206 and sum(len(s) for s in states) == 25650
    assert lowdim_sha256(np.concatenate(states), np.concatenate(actions)) == LOWDIM_SHA256
    s2, a2 = load_pusht_lowdim(shared_zarr)
    assert all(np.array_equal(x, y) for x, y in zip(states, s2))
    assert all(np.array_equal(x, y) for x, y in zip(actions, a2))


def test_reads_a_zip_store(tmp_path):
    src = small_store(tmp_path / "s.zarr")
    zpath = tmp_path / "s.zarr.zip"
    with zipfile.ZipFile(zpath, "w") as z:
        for f in src.rglob("*"):
            if f.is_file():
                z.write(f, f.relative_to(src).as_posix())
    buf = read_replay_buffer(zpath)
    assert buf.n_episodes == 2 and np.array_equal(buf.episode_ends, [4, 10])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"drop": "action"}, "missing key data/action"),
        ({"drop": "episode_ends"}, "missing key meta/episode_ends"),
        ({"action_len": 9}, "data/action has 9 steps, meta/episode_ends says 10"),
        ({"ends": (6, 4, 10)}, "not increasing at episode 1"),
        ({"ends": (4, 4, 10)}, "not increasing at episode 1"),
    ],
)
def test_broken_stores_are_rejected_with_a_reason(tmp_path, kwargs, message):
    path = small_store(tmp_path / "broken.zarr", **kwargs)
    with pytest.raises(ReplayBufferError, match=message):
        read_replay_buffer(path)


def test_not_a_store(tmp_path):
    with pytest.raises(ReplayBufferError, match="no such file"):
        read_replay_buffer(tmp_path / "missing.zarr")


@pytest.mark.parametrize("form", ["zarr", "folder", "zip"])
def test_download_from_a_local_source(tmp_path, shared_zarr, form, capsys):
    if form == "zarr":
        source = shared_zarr
    elif form == "folder":
        source = shared_zarr.parent
    else:  # the layout of Diffusion Policy's pusht.zip
        source = tmp_path / "pusht.zip"
        with zipfile.ZipFile(source, "w", zipfile.ZIP_STORED) as z:
            for f in shared_zarr.rglob("*"):
                if f.is_file():
                    z.write(
                        f,
                        "pusht/pusht_cchi_v7_replay.zarr/" + f.relative_to(shared_zarr).as_posix(),
                    )
    dest = tmp_path / "data"
    assert main(["data", "download", "pusht", "--dest", str(dest), "--source", str(source)]) == 0
    final = dest / "pusht" / "pusht_cchi_v7_replay.zarr"
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(final)
    assert same_files(final, shared_zarr)  # verified by the download: the source's bytes
    assert sorted(p.name for p in (dest / "pusht").iterdir()) == ["pusht_cchi_v7_replay.zarr"]


def test_download_rejects_a_corrupted_source_and_writes_nothing(tmp_path, shared_zarr):
    bad = tmp_path / "bad" / "pusht_cchi_v7_replay.zarr"
    shutil.copytree(shared_zarr, bad)
    g = zarr.open_group(str(bad), mode="r+")
    state = g["data/state"][:]
    state[100, 0] += 1.0  # one value changed: the checksum must catch it
    g["data/state"][:] = state
    dest = tmp_path / "data"
    with pytest.raises(ReplayBufferError, match="checksum"):
        download_pusht(dest=dest, source=str(bad), quiet=True)
    assert list((dest / "pusht").iterdir()) == []  # no half-written dataset, no temp left


def test_download_keeps_a_good_copy_when_the_new_one_is_bad(tmp_path, shared_zarr):
    dest = tmp_path / "data"
    final = good_copy(dest, shared_zarr)
    small = small_store(tmp_path / "small.zarr")
    with pytest.raises(ReplayBufferError, match="2 episodes, expected 206"):
        download_pusht(dest=dest, source=str(small), quiet=True)
    assert same_files(final, shared_zarr)


def test_download_failure_names_the_alternative(tmp_path):
    with pytest.raises(ConnectionError, match="--source"):
        download_pusht(dest=tmp_path, source="http://127.0.0.1:9/pusht.zip", quiet=True)


def test_default_data_dir_and_missing_data_message(tmp_path, monkeypatch):
    monkeypatch.setenv("GPI_DATA_DIR", str(tmp_path / "gpidata"))
    assert default_data_dir() == tmp_path / "gpidata"
    with pytest.raises(PushTDataMissing, match="gpi data download pusht"):
        pusht_zarr_path()
    monkeypatch.delenv("GPI_DATA_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert default_data_dir() == tmp_path / "cache" / "gpi"


def test_commands_that_need_the_download_say_how_to_get_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GPI_DATA_DIR", str(tmp_path / "empty"))
    assert main(["fit", "pusht", "--out", str(tmp_path / "p.npz"), "--data", "cache"]) == 2
    assert "gpi data download pusht" in capsys.readouterr().err


def _damaged_copy(tmp_path, shared_zarr, how):
    bad = tmp_path / how / "pusht_cchi_v7_replay.zarr"
    shutil.copytree(shared_zarr, bad)
    chunk = bad / "data" / "img" / "7.0.0.0"
    if how == "truncated":
        chunk.write_bytes(chunk.read_bytes()[:100])
    elif how == "missing":
        chunk.unlink()
    else:  # corrupted: bytes flipped inside the compressed chunk
        raw = bytearray(chunk.read_bytes())
        for i in range(200, 260):
            raw[i] ^= 0xFF
        chunk.write_bytes(bytes(raw))
    return bad


def test_download_checks_every_array_and_keeps_the_good_copy(tmp_path, shared_zarr):
    dest = tmp_path / "data"
    final = good_copy(dest, shared_zarr)
    for how in ("truncated", "missing", "corrupted"):
        bad = _damaged_copy(tmp_path, shared_zarr, how)
        with pytest.raises(ReplayBufferError, match="data/img"):
            download_pusht(dest=dest, source=str(bad), quiet=True)
        assert sorted(p.name for p in (dest / "pusht").iterdir()) == [final.name]
    assert same_files(final, shared_zarr)  # the good copy is untouched


@pytest.mark.parametrize("how", ["truncated", "missing"])
def test_reading_a_damaged_store_names_the_file_and_the_array(tmp_path, shared_zarr, how):
    bad = _damaged_copy(tmp_path, shared_zarr, how)
    with pytest.raises(ReplayBufferError, match=f"{bad}: data/img"):
        read_replay_buffer(bad, keys=("state", "img"))


def test_a_failed_final_rename_puts_the_previous_copy_back(tmp_path, shared_zarr, monkeypatch):
    import os

    dest = tmp_path / "data"
    final = good_copy(dest, shared_zarr)
    real = os.replace

    def failing(src, dst):
        if str(src).endswith("staged/pusht_cchi_v7_replay.zarr") or "staged" in str(src):
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="disk full"):
        download_pusht(dest=dest, source=str(shared_zarr), quiet=True)
    monkeypatch.setattr(os, "replace", real)
    assert same_files(final, shared_zarr)
