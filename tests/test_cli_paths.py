"""The one output guard (gpi.cli.paths): every path option of every command is declared
an input or an output, and the guard refuses, before any work, the paths that would
lose or mix data; every input's bytes stay as they were."""

import argparse
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from gpi.cli import build_parser, main
from gpi.cli.paths import PathOption

# string options that are not paths (every other string option must be a PathOption:
# a new path option without the guard fails here)
NOT_PATHS = {
    "seeds", "address", "frame", "weighting", "projection", "backend", "horizon_mode",
    "noise_on", "subsample_mode", "composition", "state_key", "action_key", "image_key",
    "task", "minari", "env_id", "protocol", "tune_env", "metric", "actuated", "header",
    "backends", "axes", "source_format", "to", "fields", "only", "state_keys", "task_text",
}  # fmt: skip


def leaf_parsers(parser=None, name="gpi", chain=()):
    parser = parser or build_parser()
    chain = (*chain, parser)
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs or parser._defaults.get("func"):
        yield name, chain
    for sub in subs:
        for n, sp in sub.choices.items():
            yield from leaf_parsers(sp, f"{name} {n}", chain)


def string_options(chain):
    for p in chain:
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._VersionAction,
                              argparse._SubParsersAction)):  # fmt: skip
                continue
            if a.nargs == 0 or a.type not in (None, str) or a.choices is not None:
                continue
            if a.dest == argparse.SUPPRESS:
                continue
            yield a


def test_every_path_option_is_declared_to_the_guard():
    undeclared = sorted(
        {f"{name}: {'/'.join(a.option_strings) or a.dest}"
         for name, chain in leaf_parsers() for a in string_options(chain)
         if not isinstance(a, PathOption) and a.dest not in NOT_PATHS}
    )  # fmt: skip
    assert undeclared == []


# -- the guard on every command: pairs of path options set to one path -----------------
def _leaf_paths(chain):
    return [a for a in chain[-1]._actions if isinstance(a, PathOption)]


def _fill_required(name, chain, tmp, skip):
    """argv for the command `name` with its required arguments filled: choices their
    first, paths distinct files (inputs, in-place outputs) or new paths (outputs)."""
    words = name.split()[1:]
    positional, options = [], []
    for a in chain[-1]._actions:
        if a in skip or isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if a.option_strings and not a.required:
            continue
        if a.choices is not None:
            value = [str(next(iter(a.choices)))]
        elif isinstance(a, PathOption):
            p = tmp / f"req_{a.dest}"
            if a.role == "input" or a.kind == "inplace":
                p.write_text(f"input {a.dest}\n")
            value = [("t=" if a.keyed else "") + str(p)]
        else:
            value = ["1"]
        (positional if not a.option_strings else options).append((a, value))
    argv = []
    for a, v in options:
        argv += [a.option_strings[0], *v]
    return words, argv, [v for a, vs in positional for v in vs]


def _path_pairs():
    cases = []
    for name, chain in leaf_parsers():
        opts = _leaf_paths(chain)
        for i, a in enumerate(opts):
            for b in opts[i:]:
                if a is b and a.nargs not in ("+", "*"):
                    continue
                cases.append((name, a.dest, b.dest, "same"))
                # an output inside an input folder (other nestings only add files)
                for outer, inner in ((a, b), (b, a)):
                    if a is not b and outer.role == "input" and inner.role == "output":
                        cases.append((name, outer.dest, inner.dest, "nested"))
    return cases


PAIRS = _path_pairs()


def _run_pair(tmp_path, name, da, db, mode):
    chain = dict(leaf_parsers())[name]
    opts = {a.dest: a for a in _leaf_paths(chain)}
    a, b = opts[da], opts[db]
    # a name each option's format accepts, so the refusal is for being one path
    suffix = (a.suffixes or b.suffixes or (".json",))[0]
    folderish = {"folder", "replaced"}
    if mode == "same" and folderish & {a.kind, b.kind}:
        shared = tmp_path / "shared"
        shared.mkdir()
        (shared / "kept.json").write_bytes(b"the user's data\n")
        va, vb = shared, shared
    elif mode == "same":
        shared = tmp_path / f"shared{suffix}"
        shared.write_bytes(b"the user's data\n")
        va, vb = shared, shared
    else:  # a folder and a file inside it
        shared = tmp_path / "shared"
        shared.mkdir()
        inner = shared / f"inner{b.suffixes[0] if b.suffixes else '.json'}"
        inner.write_bytes(b"the user's data\n")
        va, vb = shared, inner
    words, argv, positional = _fill_required(name, chain, tmp_path, skip=(a, b))
    for act, v in ((a, va), (b, vb)):
        value = ("t=" if act.keyed else "") + str(v)
        if act.option_strings:
            argv += [act.option_strings[0], value]
        else:
            positional.append(value)
    if a is b:  # one list option given the same path twice
        argv = argv[:-2] + [argv[-2], argv[-1], argv[-1]] if a.option_strings else argv
        positional = positional + positional[-1:] if not a.option_strings else positional
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    code = main(words + positional + argv)  # positionals first: --pages takes a list
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    return code, before, after, a, b


@pytest.mark.parametrize("name,da,db,mode", PAIRS)
def test_paths_that_are_one_file_or_nest_are_refused_and_nothing_changes(
    tmp_path, capsys, name, da, db, mode
):
    code, before, after, a, b = _run_pair(tmp_path, name, da, db, mode)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, (name, da, db, mode, err)
    said = ("same file", "lies inside", "is a f", "exists", "expected a")
    assert any(w in err[0] for w in said), err
    kinds = {a.kind, b.kind}
    compatible = kinds <= {"folder", "replaced", "any"} or not kinds & {"folder", "replaced"}
    both_suffixed = bool(a.suffixes and b.suffixes)
    if mode == "same" and a is not b and compatible and not both_suffixed:
        assert "same file" in err[0] or "exists" in err[0], err
    assert after == before


def _outputs():
    for name, chain in leaf_parsers():
        for a in _leaf_paths(chain):
            if a.role == "output" and a.kind != "inplace":
                yield name, a.dest


@pytest.mark.parametrize("where", ["under-a-file", "read-only-fs"])
@pytest.mark.parametrize("name,dest", list(_outputs()))
def test_an_unwritable_output_is_one_line_before_any_work(tmp_path, capsys, name, dest, where):
    chain = dict(leaf_parsers())[name]
    a = {x.dest: x for x in _leaf_paths(chain)}[dest]
    words, argv, positional = _fill_required(name, chain, tmp_path, skip=(a,))
    (tmp_path / "file").write_text("x")
    base = tmp_path / "file" if where == "under-a-file" else "/proc/gpi-nowhere"
    out = f"{base}/out{a.suffixes[0] if a.suffixes else ''}"
    value = ("t=" if a.keyed else "") + out
    if a.option_strings:
        argv += [a.option_strings[0], value]
    else:
        positional.append(value)
    assert main(words + positional + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert ("is a file, not a folder" in err[0]) or ("cannot write" in err[0]), err


def test_the_same_file_spelled_another_way_is_refused(tmp_path, capsys):
    src = tmp_path / "results.json"
    src.write_text('{"kept": true}\n')
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.json").symlink_to(src)
    os.link(src, tmp_path / "hard.json")
    for spelled in ("link.json", "hard.json", "./results.json", "sub/../results.json"):
        old = os.getcwd()
        os.chdir(tmp_path)
        try:
            code = main(["report", str(src), "--out", spelled])
        finally:
            os.chdir(old)
        assert code == 2 and "the same file" in capsys.readouterr().err, spelled
    assert src.read_text() == '{"kept": true}\n'


def test_issue_cases_of_data_loss_are_refused(tmp_path, capsys):
    f = tmp_path / "d.npz"
    f.write_bytes(b"demos")
    rec = tmp_path / "e.rrd"
    rec.write_bytes(b"recording")
    folder = tmp_path / "episodes"
    folder.mkdir()
    (folder / "episode_0.hdf5").write_bytes(b"episode")
    cases = [
        ["fit", "pusht", "--data", str(f), "--out", str(f)],
        ["eval", "pusht", "--policy-file", str(f), "--out", str(f)],
        ["eval", "pusht", "--extra-demos", str(f), "--out", str(f)],
        ["eval", "pusht", "--extra-demos", str(f), str(f)],  # the demos twice
        ["eval", "aloha", "--task", "insertion", "--demos", str(folder),
         "--out", str(folder / "episode_0.hdf5")],
        ["report", str(f), "--out", str(f)],
        ["viz", "pusht", "--seed", "1", "--out", str(rec), "--plot", str(rec)],
        ["viz", "pusht", "--seed", "1", "--out", str(tmp_path / "x.rrd"),
         "--plot", str(tmp_path / "x.jpg")],  # PNG bytes in a .jpg
        ["eval", "pusht", "--out", str(tmp_path / "r.json"), "--viz", str(tmp_path / "r.json")],
        ["eval", "pusht", "--out", ""],
    ]  # fmt: skip
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, (argv, err)
    assert f.read_bytes() == b"demos" and rec.read_bytes() == b"recording"
    assert (folder / "episode_0.hdf5").read_bytes() == b"episode"


def test_a_replaced_output_keeps_its_mode(tmp_path):
    from gpi.io import write_json

    out = tmp_path / "r.json"
    out.write_text("{}")
    out.chmod(0o444)
    write_json(out, {"a": 1})
    assert stat.S_IMODE(out.stat().st_mode) == 0o444 and '"a": 1' in out.read_text()
    new = write_json(tmp_path / "new.json", {})
    assert stat.S_IMODE(new.stat().st_mode) == 0o644


def test_a_study_folder_is_its_own_and_is_continued_only_with_resume(tmp_path):
    import json

    from gpi.eval.study import check_study_folder

    out = tmp_path / "s"
    check_study_folder(out, "k", resume=False)  # new: fine
    (out / "points").mkdir(parents=True)
    (out / "points" / "k1.json").write_text(json.dumps({"study_point": {"study": "k"}}))
    with pytest.raises(ValueError, match="--resume continues"):
        check_study_folder(out, "k", resume=False)
    check_study_folder(out, "k", resume=True)
    with pytest.raises(ValueError, match="holds the points of study 'k'"):
        check_study_folder(out, "beta", resume=True)
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        check_study_folder(tmp_path / "f", "k", resume=True)


def test_report_refuses_results_that_cannot_be_and_side_files_of_another_kind(tmp_path, capsys):
    import json

    good = {"task": "pusht", "protocol": "dp", "seeds": [0, 2], "n_episodes": 2,
            "per_episode": [{}, {}], "pc_success": 50.0, "avg_max_reward": 0.5}  # fmt: skip
    for change, match in (({"pc_success": 250}, "pc_success 250"),
                          ({"n_episodes": -5}, "n_episodes -5"),
                          ({"avg_max_reward": float("nan")}, "avg_max_reward nan")):  # fmt: skip
        f = tmp_path / "r.json"
        f.write_text(json.dumps({**good, **change}))
        assert main(["report", str(f), "--out", str(tmp_path / "r.md")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(good))
    assert main(["report", str(ok), "--out", str(tmp_path / "r.md")]) == 2  # fields missing
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lacks or mangles a field" in err[0], err
    real = Path(__file__).resolve().parents[1] / "results" / "pusht_knn_dp.json"
    ok.write_text(real.read_text())  # a whole results file, as gpi eval wrote it
    side = tmp_path / "side.json"  # a results file where a bench file is expected
    side.write_text(real.read_text())
    for flag in ("--bench", "--compare", "--executors", "--lerobot"):
        assert main(["report", str(ok), "--out", str(tmp_path / "r.md"), flag, str(side)]) != 0
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not a" in err[0], (flag, err)


@pytest.mark.parametrize("name,dest", list(_outputs()))
def test_an_output_of_the_other_kind_is_refused(tmp_path, capsys, name, dest):
    """A folder where a file is written (`gpi fit pusht --out DIR`, `gpi report --out
    DIR`) and a file where a folder is (`--video FILE`), before any work."""
    chain = dict(leaf_parsers())[name]
    a = {x.dest: x for x in _leaf_paths(chain)}[dest]
    if a.kind not in ("file", "folder", "replaced"):
        pytest.skip(f"{a.kind}: no kind to contradict")
    words, argv, positional = _fill_required(name, chain, tmp_path, skip=(a,))
    other = tmp_path / f"other{a.suffixes[0] if a.suffixes else ''}"
    if a.kind == "file":
        other.mkdir()  # a folder where a file is written
    else:
        other.write_text("the user's file\n")
    value = ("t=" if a.keyed else "") + str(other)
    if a.option_strings:
        argv += [a.option_strings[0], value]
    else:
        positional.append(value)
    assert main(words + positional + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("is a folder" in err[0] or "is a file" in err[0]), err
    if a.kind != "file":
        assert other.read_text() == "the user's file\n"


@pytest.mark.skipif(
    __import__("importlib").util.find_spec("gym_pusht") is None, reason="needs gym-pusht"
)
def test_sigterm_during_an_evaluation_is_one_line_and_exit_143(tmp_path):
    """Before: SIGTERM inside the search kernels ended in a traceback (and, sent to the
    process group, one per worker and one from the pool's thread)."""
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "gpi.cli", "eval", "pusht", "--seed",
                             "100000", "--episodes", "5000", "--workers", "2", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    time.sleep(10)  # the policy fitted, the workers' episodes running
    assert proc.poll() is None
    os.killpg(proc.pid, signal.SIGTERM)  # the whole group, as systemd or slurm do
    _, err = proc.communicate(timeout=60)
    lines = err.decode().strip().splitlines()
    assert proc.returncode == 128 + signal.SIGTERM
    assert lines == ["gpi eval pusht: terminated (signal 15)"], lines


def test_a_folder_replaced_whole_keeps_what_lies_inside_it(tmp_path, capsys):
    """Before: `gpi data generate pusht --out DIR` deleted DIR with the input inside."""
    from gpi.data.replay import write_replay_buffer

    own = tmp_path / "mine"
    own.mkdir()
    (own / "notes.txt").write_text("mine")
    data = own / "d.zarr"
    data.mkdir()
    assert main(["data", "generate", "pusht", "--seeds", "10000000:10000001",
                 "--data", str(data), "--out", str(own)]) == 2  # fmt: skip
    assert "replaced whole" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a replay buffer"):
        write_replay_buffer(own, {"state": np.zeros((2, 5))}, [2])
    assert (own / "notes.txt").read_text() == "mine" and data.is_dir()


def test_the_cache_word_is_the_path_it_stands_for(tmp_path, capsys, monkeypatch):
    """Before: `--data cache --out <the cached zarr>` replaced the downloaded demos."""
    from gpi.data.pusht import pusht_zarr_path
    from gpi.data.replay import write_replay_buffer

    monkeypatch.setenv("GPI_DATA_DIR", str(tmp_path))
    cached = tmp_path / "pusht" / "pusht_cchi_v7_replay.zarr"
    write_replay_buffer(cached, {"state": np.zeros((2, 5)), "action": np.zeros((2, 2))}, [2])
    assert pusht_zarr_path() == cached
    assert main(["data", "generate", "pusht", "--seeds", "10000000:10000001",
                 "--data", "cache", "--out", str(cached)]) == 2  # fmt: skip
    assert "the same file" in capsys.readouterr().err


def test_a_commands_options_before_its_subcommand_are_refused(tmp_path, capsys):
    """Before: `gpi fit --k 2 --beta 9 pusht` saved k=5, beta=3."""
    assert main(["fit", "--k", "2", "pusht", "--out", str(tmp_path / "p.npz")]) == 2
    assert "--k: gpi fit's option, given before `pusht`" in capsys.readouterr().err
    assert not (tmp_path / "p.npz").exists()


def test_study_report_refuses_what_it_cannot_place_before_writing(tmp_path, capsys):
    import json

    for a in ("a", "b"):
        f = tmp_path / a / "tuned" / "horizon"
        f.mkdir(parents=True)
        (f / "summary.json").write_text(json.dumps({"study": "horizon", "points": []}))
        (f / "figure.png").write_bytes(b"png " + a.encode())
    out = tmp_path / "doc" / "studies.md"
    assert main(["study", "report", str(tmp_path / "a/tuned/horizon"),
                 str(tmp_path / "b/tuned/horizon"), "--out", str(out)]) == 2  # fmt: skip
    assert "as another folder's" in capsys.readouterr().err
    (tmp_path / "b/tuned/horizon/summary.json").write_text("[1, 2]")
    assert main(["study", "report", str(tmp_path / "b/tuned/horizon"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a study summary" in err[0]
    assert not (tmp_path / "doc").exists()  # nothing written


@pytest.mark.parametrize("record", ["[1]", "{}", '{"runs": 5}'])
def test_validate_rank_refuses_what_is_not_a_tune_record(tmp_path, capsys, record):
    from gpi.validate import rank_candidates

    with pytest.raises(ValueError, match="not a `gpi tune` record"):
        rank_candidates(tmp_path, __import__("json").loads(record))


def test_report_refuses_summaries_that_contradict_their_episodes(tmp_path, capsys):
    import json

    real = json.loads((Path(__file__).resolve().parents[1] / "results" /
                       "pusht_knn_dp.json").read_text())  # fmt: skip
    for change, match in (({"pc_success": 100.0}, "of its episodes succeed"),
                          ({"avg_max_reward": 0.1}, "episodes' mean"),
                          ({"seeds": "abc"}, "seeds 'abc'"),
                          ({"per_episode": None}, "per_episode is not")):  # fmt: skip
        f = tmp_path / "r.json"
        f.write_text(json.dumps({**real, **change}))
        assert main(["report", str(f), "--out", str(tmp_path / "r.md")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err


def test_a_fresh_training_refuses_a_folder_holding_a_checkpoint(tmp_path):
    from gpi.training import start_record

    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(ValueError, match="holds a checkpoint; --resume continues it"):
        start_record(tmp_path, "dp", None, dict, resume=False)
