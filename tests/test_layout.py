"""The package's import layout: gpi.data's modules form no import circle, each imports
alone in a fresh interpreter, and none pulls in an optional heavy package."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import gpi.data

DATA = Path(gpi.data.__file__).resolve().parent
MODULES = sorted(
    "gpi.data" if f.stem == "__init__" else f"gpi.data.{f.stem}" for f in DATA.glob("*.py")
)
# the only packages a gpi.data module may import inside a function: optional ones
# (an extra, or another package's), which `import gpi.data` must not need
OPTIONAL = {"h5py", "zarr", "numcodecs", "pyarrow", "av", "minari", "gymnasium", "PIL"}
HEAVY = ("torch", "gymnasium", "gym_pusht", "h5py", "pyarrow", "zarr", "av", "minari")


def _file(module: str) -> Path:
    return DATA / ("__init__.py" if module == "gpi.data" else f"{module.rsplit('.', 1)[1]}.py")


def _top_level(tree: ast.Module):
    """The import statements run when the module is imported: at module level, in
    if/try/with blocks and class bodies, not in functions nor under TYPE_CHECKING."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo += node.orelse
        elif not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            todo += [c for c in ast.iter_child_nodes(node) if isinstance(c, ast.stmt)]


def _targets(node, module: str) -> set[str]:
    """The gpi.data modules an import statement runs."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative: from the package of `module`
            pkg = module if module == "gpi.data" else module.rsplit(".", 1)[0]
            parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
            base = ".".join([*parts, base] if base else parts)
        # `from pkg import sub` runs the submodule too
        names = [base, *(f"{base}.{a.name}" for a in node.names)]
    return {n for n in names if n in MODULES}


def _graph() -> dict[str, set[str]]:
    """Module → the gpi.data modules its top-level imports run."""
    graph = {}
    for m in MODULES:
        tree = ast.parse(_file(m).read_text())
        graph[m] = set().union(*(_targets(n, m) for n in _top_level(tree))) - {m}
    return graph


def test_gpi_data_modules_import_no_circle():
    graph = _graph()
    assert "gpi.data.registry" in graph["gpi.data"]  # the parse sees the imports
    assert "gpi.data.types" in graph["gpi.data.registry"]
    done: set[str] = set()

    def visit(m: str, path: list[str]):
        if m in path:
            cycle = path[path.index(m) :] + [m]
            pytest.fail("import circle in gpi.data: " + " -> ".join(cycle))
        if m in done:
            return
        for n in sorted(graph[m]):
            visit(n, [*path, m])
        done.add(m)

    for m in MODULES:
        visit(m, [])


def _inner_imports(tree: ast.Module):
    """(import statement, the names it imports) run inside functions, not at import."""
    top = set(map(id, _top_level(tree)))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in top:
            if isinstance(node, ast.Import):
                yield node, [a.name for a in node.names]
            else:
                yield node, [node.module or ""]


def test_gpi_data_function_level_imports_are_optional_packages_only():
    """gpi.data modules import each other (and the standard library, numpy…) at the
    top; inside a function only the optional packages, imported when used."""
    bad = []
    for m in MODULES:
        for node, names in _inner_imports(ast.parse(_file(m).read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                bad.append(f"{m}:{node.lineno}: a relative import")
                continue
            for name in names:
                if name.split(".")[0] not in OPTIONAL:
                    bad.append(f"{m}:{node.lineno}: import {name}")
    assert not bad, "imports inside functions that belong at the top: " + "; ".join(bad)


@pytest.mark.parametrize("module", MODULES)
def test_each_gpi_data_module_imports_alone(module):
    code = f"import sys, {module}; print([m for m in {HEAVY!r} if m in sys.modules])"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"import {module} pulls in {r.stdout.strip()}"


def test_core_import_needs_no_torch_nor_gym():
    code = (
        "import sys, gpi; print([m for m in ('torch', 'gymnasium', 'gym_pusht') "
        "if m in sys.modules])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_eval_imports_neither_tasks_nor_bench():
    # the evaluation machinery serves every task: tasks come to it through the harness's
    # registry of runners (names, imported when a task runs), never by import
    folder = DATA.parent / "eval"
    for f in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                assert not name.startswith(("gpi.tasks", "gpi.bench")), f"{f.name}: {name}"


def test_each_tasks_protocols_live_with_the_task():
    """eval/ holds what protocols share (the record, the seed syntax, the reserved
    generation seeds); each task's table is the task's own module."""
    import gpi.eval.protocols as shared
    from gpi.eval.protocols import Protocol
    from gpi.tasks.aloha.protocols import ALOHA_PROTOCOLS
    from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS
    from gpi.tasks.robomimic.protocols import ROBOMIMIC_PROTOCOLS

    assert not [n for n in vars(shared) if n.endswith("PROTOCOLS")]
    for table in (PUSHT_PROTOCOLS, ROBOMIMIC_PROTOCOLS, ALOHA_PROTOCOLS):
        assert table and all(isinstance(p, Protocol) and p.name == k for k, p in table.items())


# function-level gpi imports that stay there: gpi.search.kernels imports numba (an
# optional package) at its top, so the search imports it where it is used
_OPTIONAL_GPI = {("gpi.search.base", "gpi.search"), ("gpi.search.warmup", "gpi.search")}


def test_gpi_modules_import_each_other_at_the_top():
    """Every edge between gpi's modules is at the top of the importing module; inside
    functions only optional packages (and the gpi module that needs numba)."""
    root = DATA.parent
    bad = []
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root.parent).with_suffix("")
        module = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        for node, names in _inner_imports(ast.parse(f.read_text())):
            for name in names:
                if name.split(".")[0] == "gpi" and (module, name) not in _OPTIONAL_GPI:
                    bad.append(f"{module}:{node.lineno}: {name}")
    assert not bad, "gpi imports inside functions: " + "; ".join(bad)
