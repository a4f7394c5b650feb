"""Every reader under random damage (issue 28 §3): a fixture file of each format,
mutated (truncated, bytes flipped, a key or attribute deleted or edited, a dtype
changed), either reads to the same arrays as before or raises `DataError`, never
another exception. Flipped bytes may read as other numbers where the format carries
no checksum; gpi's own policy files do, and there every flip is detected.

hypothesis with a fixed seed (derandomized): the same mutations on every run."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
h5py = pytest.importorskip("h5py")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gpi.data import load_demos  # noqa: E402
from gpi.data.types import DataError  # noqa: E402

SETTINGS = settings(max_examples=60, derandomize=True, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))  # fmt: skip
T_EPISODES = (6, 4, 5)


def _episodes():
    rng = np.random.default_rng(0)
    obs = [rng.normal(size=(n, 3)) for n in T_EPISODES]
    act = [rng.normal(size=(n, 2)) for n in T_EPISODES]
    return obs, act


def _write(fmt: str, root: Path) -> Path:
    """The format's fixture under root (a new folder), from the same episodes."""
    from gpi.data.types import DemoSet

    obs, act = _episodes()
    demos = DemoSet(obs, act, "x", "x")
    root.mkdir(parents=True)
    if fmt == "gpi-npz":
        from gpi.data.gpi_npz import write_gpi_npz

        return write_gpi_npz(demos, root / "d.npz")
    if fmt == "episodes-npz":
        arrays = {f"demo{i}/{k}": v for i, (o, a) in enumerate(zip(obs, act))
                  for k, v in (("observations", o), ("actions", a))}  # fmt: skip
        np.savez(root / "e.npz", **arrays)
        return root / "e.npz"
    if fmt == "dp-zarr":
        from gpi.data.replay import write_replay_buffer

        return write_replay_buffer(root / "d.zarr", {"state": np.concatenate(obs),
                                   "action": np.concatenate(act)}, np.cumsum(T_EPISODES),
                                   chunk_steps=4)  # fmt: skip
    if fmt == "robomimic":
        from gpi.data.robomimic import write_robomimic

        eps = [
            {"actions": a, "states": o, "rewards": np.zeros(len(a)), "dones": np.zeros(len(a)),
             "obs": {"state": o}, "next_obs": {"state": o}}
            for o, a in zip(obs, act)
        ]  # fmt: skip
        return write_robomimic(root / "d.hdf5", eps, {"env_name": "x"})
    if fmt == "aloha":
        from gpi.data.aloha import write_aloha_episode

        for i, (o, a) in enumerate(zip(obs, act)):
            write_aloha_episode(root / f"episode_{i}.hdf5", o, np.c_[a, a[:, :1]])
        return root
    if fmt == "lerobot":
        from gpi.data.convert import convert_demos
        from gpi.data.gpi_npz import write_gpi_npz

        src = write_gpi_npz(demos, root / "src.npz")
        out = convert_demos(src, root / "lr", "lerobot")
        src.unlink()
        return out
    if fmt == "minari":
        from gpi.data.convert import convert_demos
        from gpi.data.gpi_npz import write_gpi_npz

        src = write_gpi_npz(demos, root / "src.npz")
        out = convert_demos(src, root / "tiny-v0", "minari")
        src.unlink()
        return out
    raise AssertionError(fmt)


FORMATS = ("gpi-npz", "episodes-npz", "dp-zarr", "robomimic", "aloha", "lerobot", "minari")


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    pytest.importorskip("pyarrow")
    out = {}
    base = tmp_path_factory.mktemp("fuzz")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fmt in FORMATS:
            if fmt == "minari":
                pytest.importorskip("minari")
            path = _write(fmt, base / fmt)
            out[fmt] = (path, _read(path))
    return out


def _read(path: Path):
    d = load_demos(path, state_keys="state" if path.suffix == ".hdf5" else None)
    return [np.asarray(o, np.float64) for o in d.observations], [
        np.asarray(a, np.float64)[:, :2] for a in d.actions
    ]


def _files(path: Path) -> list[Path]:
    return sorted(q for q in ([path] if path.is_file() else path.rglob("*")) if q.is_file())


def _mutate(path: Path, draw) -> str:
    """One random damage to one of the fixture's files; returns what was done."""
    files = _files(path)
    f = draw(st.sampled_from(files))
    data = f.read_bytes()
    kind = draw(st.sampled_from(["truncate", "flip", "structure"]))
    if kind == "truncate" or not data:
        n = draw(st.integers(0, max(len(data) - 1, 0)))
        f.write_bytes(data[:n])
        return f"truncate {f.name} to {n}"
    if kind == "flip":
        i = draw(st.integers(0, len(data) - 1))
        f.write_bytes(data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1 :])
        return f"flip {f.name}[{i}]"
    if f.suffix in (".hdf5", ".h5"):
        return _mutate_hdf5(f, draw)
    if f.suffix == ".json" or f.name.endswith("zarray") or f.name.endswith("zattrs") \
            or f.name.endswith("zgroup"):  # fmt: skip
        return _mutate_json(f, draw)
    if f.suffix == ".npz":
        return _mutate_npz(f, draw)
    n = draw(st.integers(0, max(len(data) - 1, 0)))
    f.write_bytes(data[:n])
    return f"truncate {f.name} to {n}"


def _mutate_hdf5(f: Path, draw) -> str:
    with h5py.File(f, "r+") as h:
        names = []
        h.visititems(lambda n, o: names.append(n))
        attrs = [(n, a) for n in ["/", *names] for a in h[n].attrs]
        what = draw(st.sampled_from(["delete", "dtype", "attr"]))
        if what == "attr" and attrs:
            n, a = draw(st.sampled_from(attrs))
            v = draw(st.sampled_from([None, "7", "[1, 2]", '{"a": 1}', "not json"]))
            if v is None:
                del h[n].attrs[a]
            else:
                h[n].attrs[a] = v
            return f"attr {n}.{a} = {v}"
        name = draw(st.sampled_from(names))
        obj = h[name]
        if what == "dtype" and isinstance(obj, h5py.Dataset):
            v = obj[()]
            del h[name]
            to = draw(st.sampled_from(["S3", "int8", "float16", "complex64", "scalar"]))
            try:
                h[name] = np.float64(1.0) if to == "scalar" else np.asarray(v).astype(to)
            except (TypeError, ValueError):  # e.g. names that are no numbers: a scalar
                h[name], to = np.float64(1.0), "scalar"
            return f"dtype {name} -> {to}"
        del h[name]
        return f"delete {name}"


def _mutate_json(f: Path, draw) -> str:
    try:
        obj = json.loads(f.read_text())
    except (ValueError, UnicodeDecodeError):
        f.write_text("{")
        return f"json {f.name} broken"
    if isinstance(obj, dict) and obj:
        key = draw(st.sampled_from(sorted(obj)))
        v = draw(st.sampled_from([None, 0, -1, 10**9, "x", [1], {"a": 1}]))
        if v is None:
            del obj[key]
        else:
            obj[key] = v
        f.write_text(json.dumps(obj))
        return f"json {f.name}: {key} = {v}"
    f.write_text(json.dumps([obj]))
    return f"json {f.name} wrapped in a list"


def _mutate_npz(f: Path, draw) -> str:
    with np.load(f) as z:
        arrays = {k: z[k] for k in z.files}
    key = draw(st.sampled_from(sorted(arrays)))
    what = draw(st.sampled_from(["delete", "dtype", "rows"]))
    if what == "delete":
        del arrays[key]
    elif what == "dtype":
        to = draw(st.sampled_from(["S3", "int8", "complex64"]))
        arrays[key] = arrays[key].astype(to)
        np.savez(f, **arrays)
        return f"npz {key}: dtype -> {to}"
    else:
        arrays[key] = arrays[key][:-1] if arrays[key].ndim else arrays[key]
    np.savez(f, **arrays)
    return f"npz {key}: {what}"


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_damaged_file_reads_the_same_or_raises_data_error(fixtures, tmp_path_factory, fmt):
    path0, (obs0, act0) = fixtures[fmt]

    @SETTINGS
    @given(st.data())
    def check(data):
        work = tmp_path_factory.mktemp(f"m-{fmt}")
        path = work / path0.name
        (shutil.copytree if path0.is_dir() else shutil.copyfile)(path0, path)
        what = _mutate(path, data.draw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                obs, act = _read(path)
            except DataError:
                return
            except Exception as exc:  # the property: no other type, ever
                raise AssertionError(f"{fmt}, {what}: {type(exc).__name__}: {exc}") from exc
        if what.startswith("flip") or what.endswith(("-> int8", "-> float16", ": dtype")):
            # no checksum in this format: other numbers may come back, as they may from
            # a file rewritten with narrower numbers (a valid file of other values)
            return
        same = len(obs) == len(obs0) and all(
            a.shape == b.shape and np.allclose(a, b, equal_nan=True)
            for a, b in zip([*obs, *act], [*obs0, *act0])
        )
        assert same, f"{fmt}, {what}: read without an error to other arrays"

    check()


def test_every_flipped_byte_of_a_policy_file_is_detected(tmp_path):
    """gpi's policy files carry a SHA-256: a flip anywhere is an error, never a policy
    that acts differently."""
    from gpi import GPIPolicy

    obs, act = _episodes()
    p = tmp_path / "p.npz"
    GPIPolicy(actuated=[0, 1]).fit(obs, act).save(p)
    data = p.read_bytes()

    @SETTINGS
    @given(st.integers(0, len(data) - 1), st.integers(1, 255))
    def check(i, x):
        q = tmp_path / "q.npz"
        q.write_bytes(data[:i] + bytes([data[i] ^ x]) + data[i + 1 :])
        try:
            loaded = GPIPolicy.load(q)
        except ValueError:
            return
        # a flip in the zip's own bookkeeping that leaves every member's content
        # intact: the same policy, the same actions
        ref = GPIPolicy.load(p)
        X = np.concatenate(obs)
        np.testing.assert_array_equal(loaded.act_batch(X), ref.act_batch(X))

    check()


# -- the dp-zarr reader's dtypes: the one array check (issue 41) ---------------------------
def _dp_zarr(root: Path, state, action=None, ends=None) -> Path:
    import zarr

    from gpi.data.replay import write_replay_buffer

    state = np.asarray(state)
    n = len(state)
    action = np.zeros((n, 2)) if action is None else np.asarray(action)
    path = write_replay_buffer(root / "d.zarr", {"state": state, "action": action}, [n // 2, n])
    if ends is not None:  # as another writer may store them (the writer here takes ints)
        zarr.open_group(str(path), mode="a")["meta"].create_array(
            "episode_ends", data=np.asarray(ends), overwrite=True
        )
    return path


@pytest.mark.parametrize(
    "state,match",
    [
        (np.ones((6, 5)) + 1j, "complex"),
        (np.full((6, 5), 2**53 + 1, np.int64), "beyond 2\\*\\*53"),
        (np.full((6, 5), "1.5"), "not real numbers"),
    ],
    ids=["complex", "int-beyond-2**53", "text"],
)
def test_the_dp_zarr_reader_refuses_what_a_float64_cannot_hold(tmp_path, state, match):
    """Before: the imaginary part was dropped and 2**53 + 1 read as 2**53 (act [256, 0])."""
    path = _dp_zarr(tmp_path, state)
    with pytest.raises(DataError, match=match):
        load_demos(path)


def test_the_dp_zarr_reader_keeps_exact_integers_and_refuses_fractional_ends(tmp_path):
    d = load_demos(_dp_zarr(tmp_path / "a", np.arange(30, dtype=np.int64).reshape(6, 5)))
    assert d.observations[0].dtype == np.float64 and d.observations[1][-1, -1] == 29
    with pytest.raises(DataError, match="episode_ends holds float64"):
        load_demos(_dp_zarr(tmp_path / "b", np.zeros((6, 5)), ends=np.array([2.5, 6.0])))
    d = load_demos(_dp_zarr(tmp_path / "c", np.zeros((6, 5)), ends=np.array([2.0, 6.0])))
    assert [len(o) for o in d.observations] == [2, 4]  # whole-number floats read as counts


@pytest.mark.parametrize(
    "state,action,match",
    [
        (np.zeros((6, 4)), None, r"state of shape \(3, 4\)"),
        (np.zeros((6, 5, 1)), None, r"state of shape \(3, 5, 1\)"),
        (np.zeros((6, 5)), np.zeros((6, 1)), r"action of shape \(3, 1\)"),
    ],
    ids=["4-state-columns", "state-(N,5,1)", "1-action-column"],
)
def test_pusht_readers_refuse_another_layout_naming_the_file(tmp_path, state, action, match):
    """Before: an IndexError (4 columns, (N, 5, 1)) or one action column broadcast to x
    and y."""
    from gpi.data.pusht import load_extra_pusht_demos, load_pusht_lowdim

    path = _dp_zarr(tmp_path, state, action)
    for read in (load_pusht_lowdim, lambda p: load_extra_pusht_demos([p])):
        with pytest.raises(DataError, match=match) as info:
            read(path)
        assert str(path) in str(info.value)


def test_fit_refuses_integers_a_float64_would_round():
    """Before: GPIPolicy.fit took int64 states beyond 2**53 and act gave [0, 0]."""
    from gpi import GPIPolicy

    s = np.c_[np.arange(5) + 2**53, np.zeros(5)].astype(np.int64)
    s[:, 0] += np.arange(5)  # distinct as integers, not as float64
    with pytest.raises(ValueError, match="2\\*\\*53"):
        GPIPolicy().fit([s])
    pol = GPIPolicy().fit([np.c_[np.arange(5.0), np.zeros(5)]])
    with pytest.raises(ValueError, match="2\\*\\*53"):
        pol.act(np.array([2**53 + 1, 0], dtype=np.int64))
