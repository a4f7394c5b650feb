"""The one output guard: every path option of every `gpi` command is declared an input
or an output where it is defined (`input_path`, `output_path`: argparse actions), and
`guard_paths` checks them all before the command does any work.

What it refuses, in one line naming the options:
- an empty path;
- two options that are the same file (resolved: links, `./`, `..`, and hard links
  by inode), inputs included (`--extra-demos X X` would add the demos twice);
- an output that lies inside an input folder (writing it would change the data);
- a folder where a file is written and a file where a folder is; a parent that is a
  file; a dangling symlink; a place that cannot be written; a `new` output that
  exists; an output whose suffix names another format (`--plot F.jpg`, PNG bytes);
- an in-place file (README blocks) that does not exist.

A test walks the parser and fails for any path-like option not declared here.
"""

from __future__ import annotations

import argparse
import functools
import os
import tempfile
from pathlib import Path

from gpi.data.pusht import pusht_zarr_path

__all__ = [
    "PUSHT_DATA_ALIASES",
    "PathOption",
    "check_parent_options",
    "chosen_parsers",
    "guard_paths",
    "input_path",
    "mark_commands",
    "output_path",
    "path_options",
]

# what an output is: "file", "folder" (made or written into), "replaced" (a folder the
# command replaces whole: nothing may lie inside it), "new" (must not exist: a file
# or a folder, as the command's format decides), "inplace" (an existing file the
# command rewrites: read and written)
_KINDS = ("file", "folder", "replaced", "new", "inplace", "any")


class PathOption(argparse._StoreAction):
    """A path option: `role` "input" or "output", `kind` one of _KINDS, `suffixes` the
    endings an output may have (empty: any), `aliases` words that are not paths
    ("embedded", "cache", "shipped"…)."""

    def __init__(self, option_strings, dest, role="input", kind="any", suffixes=(),
                 aliases=(), keyed=False, **kw):  # fmt: skip
        if role not in ("input", "output") or kind not in _KINDS:
            raise ValueError(f"PathOption: role {role!r}, kind {kind!r}")
        super().__init__(option_strings, dest, **kw)
        self.role, self.kind = role, kind
        self.suffixes = tuple(suffixes)
        # words that are not paths: to the path they stand for (a callable), or None
        self.aliases = dict(aliases) if isinstance(aliases, dict) else dict.fromkeys(aliases)
        self.keyed = keyed  # values are NAME=PATH


def input_path(kind: str = "any", aliases=(), keyed: bool = False):
    """`add_argument(..., action=input_path())`: a file or folder the command reads
    (`keyed`: given as NAME=PATH; `aliases`: words that are not paths, a tuple, or a
    dict to a callable giving the path the word stands for, None for none)."""
    return functools.partial(PathOption, role="input", kind=kind, aliases=aliases, keyed=keyed)


# PushT's --data words: the demos shipped in gpi (no path a command could write), and
# the downloaded copy (a path, compared with the outputs as any other)
PUSHT_DATA_ALIASES = {"embedded": None, "cache": pusht_zarr_path}


def output_path(kind: str = "file", suffixes: tuple[str, ...] = ()):
    """`add_argument(..., action=output_path("folder"))`: a path the command writes."""
    return functools.partial(PathOption, role="output", kind=kind, suffixes=suffixes)


def _subparsers(parser: argparse.ArgumentParser):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            yield from a.choices.values()


def mark_commands(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give every (sub)command parser the default `_gpi_prog` = its prog: the one
    parsed last (the deepest) sets it, so `chosen_parsers` knows the command even where
    an option shares the subparsers' dest (`gpi eval adroit --task door`)."""
    parser.set_defaults(_gpi_prog=parser.prog)
    for sp in _subparsers(parser):
        mark_commands(sp)
    return parser


def chosen_parsers(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """The parser and the subcommand parsers `args` went through, outermost first."""
    target = getattr(args, "_gpi_prog", parser.prog)

    def path_to(p):
        if p.prog == target:
            return [p]
        for sp in _subparsers(p):
            found = path_to(sp)
            if found:
                return [p, *found]
        return None

    return path_to(parser) or [parser]


def check_parent_options(parsers, argv: list[str]) -> None:
    """Refuse options of a command given before its subcommand (`gpi fit --k 2 pusht`):
    the subcommand parses its own, so the parent's would be dropped without a word."""
    words = [p.prog.split()[-1] for p in parsers[1:]]
    at = 0
    for i, parent in enumerate(parsers[1:-1], start=1):
        try:
            start = argv.index(words[i - 1], at)
            stop = argv.index(words[i], start + 1)
        except ValueError:
            return
        own = {s for a in parent._actions if a.option_strings and a.dest != "help"
               for s in a.option_strings}  # fmt: skip
        given = [t.split("=")[0] for t in argv[start + 1 : stop] if t.split("=")[0] in own]
        if given:
            raise ValueError(f"{', '.join(given)}: {parent.prog}'s option, given before "
                             f"`{words[i]}`, which does not read it; put the options of "
                             f"{parsers[i + 1].prog} after `{words[i]}`")  # fmt: skip
        at = stop


def path_options(parsers) -> list[PathOption]:
    return [a for p in parsers for a in p._actions if isinstance(a, PathOption)]


def _flag(a: PathOption) -> str:
    return a.option_strings[0] if a.option_strings else a.metavar or a.dest.upper()


def _identity(path: Path):
    """(realpath, (device, inode) or None) of a path: two names of one file compare equal."""
    real = Path(os.path.realpath(path))
    try:
        st = os.stat(real)
        return real, (st.st_dev, st.st_ino)
    except OSError:
        return real, None


def _inside(a: Path, b: Path) -> bool:
    return a != b and b in a.parents


def _check_output(flag: str, raw: str, out: Path, a: PathOption) -> None:
    if out.is_symlink() and not out.exists():
        raise ValueError(f"{flag} {raw}: a symlink to {os.readlink(out)}, which does not exist")
    if a.suffixes and out.suffix.lower() not in a.suffixes:
        raise ValueError(f"{flag} {raw}: expected a {' or '.join(a.suffixes)} file (it is "
                         f"written in that format), got {out.suffix or 'no suffix'}")  # fmt: skip
    if a.kind == "new" and out.exists():
        raise ValueError(f"{flag} {raw}: exists; choose a new path")
    if a.kind in ("file", "inplace") and (out.is_dir() or raw.endswith(("/", os.sep))):
        raise ValueError(f"{flag} {raw}: is a folder; expected a file path")
    if a.kind == "inplace" and not out.is_file():
        raise ValueError(f"{flag} {raw}: no such file (its generated blocks are filled in place)")
    if a.kind in ("folder", "replaced") and out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {raw}: is a file; expected a folder")
    for p in out.parents:
        if p.exists():
            if not p.is_dir():
                raise ValueError(f"{flag} {raw}: {p} is a file, not a folder")
            # the nearest existing folder is where the temp file and the rename happen:
            # a real probe (permissions, a read-only file system, root included)
            try:
                fd, probe = tempfile.mkstemp(dir=p, prefix=".gpi-write-check-")
                os.close(fd)
                os.unlink(probe)
            except OSError as exc:
                raise ValueError(
                    f"{flag} {raw}: cannot write in {p} ({exc.strerror or exc})"
                ) from None
            break


def guard_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse, before any work, the path options of the command `args` parsed that
    would lose or mix data (module docstring); a ValueError names them."""
    given = []  # (flag, raw, option, path)
    for a in path_options(chosen_parsers(parser, args)):
        value = getattr(args, a.dest, None)
        for raw in value if isinstance(value, list) else [value]:
            if a.keyed and raw is not None and "=" in str(raw):
                raw = str(raw).split("=", 1)[1]
            if raw is None:
                continue
            if a.role == "input" and raw in a.aliases:
                resolve = a.aliases[raw]  # the path a word stands for ("cache"), or none
                try:
                    raw = str(resolve()) if resolve is not None else None
                except (OSError, ValueError):  # nothing there yet: nothing to overwrite
                    raw = None
                if raw is None:
                    continue
            if str(raw).strip() == "":
                raise ValueError(f"{_flag(a)}: an empty path")
            if a.role == "input" and "://" in str(raw):
                continue  # a URL
            path = Path(str(raw)).expanduser()
            if a.role == "output":
                _check_output(_flag(a), str(raw), path, a)
            given.append((_flag(a), str(raw), a, path))
    ids = [_identity(p) for *_, p in given]
    for i in range(len(given)):
        for j in range(i + 1, len(given)):
            (fa, ra, a, _), (fb, rb, b, _) = given[i], given[j]
            (pa, ia), (pb, ib) = ids[i], ids[j]
            same = pa == pb or (ia is not None and ia == ib)
            both = f"{fa} {ra}" + (f" and {fb} {rb}" if fa != fb else f" and {rb}")
            if same:
                raise ValueError(f"{both}: the same file, given twice"
                                 + (" (writing it would replace the input)"
                                    if "output" in (a.role, b.role) else ""))  # fmt: skip
            # an output inside an input folder writes into the user's data; the other
            # way round (`--video DIR --demos DIR/d.npz`) the command only adds files
            pairs = (((fa, ra, a, pa), (fb, rb, b, pb)), ((fb, rb, b, pb), (fa, ra, a, pa)))
            for (f_out, r_out, out, p_out), (f_in, r_in, inp, p_in) in pairs:
                if out.role == "output" and inp.role == "input" and _inside(p_out, p_in):
                    raise ValueError(f"{f_out} {r_out}: lies inside the input {f_in} {r_in}; "
                                     "write outputs outside the data they come from")  # fmt: skip
                if out.kind == "replaced" and inp.role == "input" and _inside(p_in, p_out):
                    raise ValueError(f"{f_in} {r_in}: lies inside {f_out} {r_out}, which is "
                                     "replaced whole; keep the input elsewhere")  # fmt: skip
