"""The code's contracts, read from the source (nothing is imported or run, so this is fast):

* the layers: ``robots <- kinematics <- executor -> vpc``. robots imports none of the others,
  kinematics only robots, vpc none of robots / kinematics / executor; executor may import all;
* executor's rooms import one way, down: ``app -> evaluation -> execution -> perception -> sim``
  (``executor/__init__.py`` and ``executor/errors.py`` stand beside the rooms: every room may
  import ``executor.errors``, which imports no room; the package face may name any room);
* no import circle among executor's modules;
* no library function over ``MAX_FUNCTION_LINES`` lines.

Every import counts: module-level, function-level and ``TYPE_CHECKING`` ones alike.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("robots", "kinematics", "executor", "vpc")
MAY_IMPORT = {  # layer -> the other layers it may import
    "robots": set(),
    "kinematics": {"robots"},
    "vpc": set(),
    "executor": {"robots", "kinematics", "vpc"},
}
ROOMS = ("sim", "perception", "execution", "evaluation", "app")  # lowest first
MAX_FUNCTION_LINES = 80


def module_name(path: Path, root: Path = REPO) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, root: Path = REPO) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``, at any depth; a relative import
    is resolved against the module's package; ``from P import name`` counts as ``P.name``
    (a submodule, or a name of P: both tie the importer to P)."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out += [(node.lineno, f"{base}.{a.name}" if a.name != "*" else base) for a in node.names]
    return out


def sources(*packages: str, root: Path = REPO) -> list[Path]:
    return sorted(p for pkg in packages for p in (root / pkg).rglob("*.py"))


def layer_violations(root: Path = REPO) -> list[str]:
    bad = []
    for path in sources(*LAYERS, root=root):
        layer = path.relative_to(root).parts[0]
        for line, mod in imports(path, root):
            top = mod.split(".")[0]
            if top in LAYERS and top != layer and top not in MAY_IMPORT[layer]:
                bad.append(f"{path.relative_to(root)}:{line} imports {mod} ({layer} may import "
                           f"{sorted(MAY_IMPORT[layer]) or 'no other layer'})")
    return bad


def room_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "executor" and parts[1] in ROOMS else None


def room_violations(root: Path = REPO) -> list[str]:
    bad = []
    for path in sources("executor", root=root):
        me = module_name(path, root)
        mine = room_of(me)
        for line, mod in imports(path, root):
            if not mod.startswith("executor"):
                continue
            theirs = room_of(mod)
            if mine is None:  # the package face and errors.py
                if me == "executor.errors" and mod != "executor.errors":
                    bad.append(f"{path.relative_to(root)}:{line} imports {mod} (errors.py imports no room)")
            elif theirs is not None and ROOMS.index(theirs) > ROOMS.index(mine):
                bad.append(f"{path.relative_to(root)}:{line} imports {mod}: room {mine} imports the "
                           f"higher room {theirs} (rooms import down: {' -> '.join(reversed(ROOMS))})")
            elif theirs is None and mod not in ("executor.errors",) and not mod.startswith("executor.errors."):
                bad.append(f"{path.relative_to(root)}:{line} imports {mod}: a room imports the "
                           "package face (import the module itself)")
    return bad


def import_graph(root: Path = REPO) -> dict[str, set[str]]:
    """executor module -> the executor modules it imports (``from P import m`` resolved to the
    module P.m where that is a module, else P)."""
    modules = {module_name(p, root) for p in sources("executor", root=root)}
    graph: dict[str, set[str]] = {}
    for path in sources("executor", root=root):
        me = module_name(path, root)
        deps = set()
        for _, mod in imports(path, root):
            while mod and mod not in modules:
                mod = mod.rpartition(".")[0]
            if mod and mod != me and not me.startswith(mod + "."):  # a package's own face: no tie
                deps.add(mod)
        graph[me] = deps
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: each strongly connected component of more than one
    module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def long_functions(root: Path = REPO, limit: int = MAX_FUNCTION_LINES) -> dict[str, int]:
    """``path:name`` -> lines of every function (methods and nested ones too) over ``limit``."""
    out = {}
    for path in sources(*LAYERS, root=root):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    out[f"{path.relative_to(root).as_posix()}:{node.name}"] = n
    return out


# --------------------------------------------------------------------------- the contracts


def test_layers_import_one_way():
    bad = layer_violations()
    assert not bad, "\n".join(bad)


def test_executor_rooms_import_down():
    bad = room_violations()
    assert not bad, "\n".join(bad)


def test_no_import_circle_in_executor():
    found = circles(import_graph())
    assert not found, f"import circles: {found}"


def test_every_executor_module_is_in_a_room():
    loose = [module_name(p) for p in sources("executor")
             if room_of(module_name(p)) is None and module_name(p) not in ("executor", "executor.errors")]
    assert not loose, f"executor modules outside the rooms {ROOMS}: {loose}"
    assert all((REPO / "executor" / room / "__init__.py").is_file() for room in ROOMS)


def test_no_library_function_over_the_limit():
    over = long_functions()
    assert not over, (f"functions over {MAX_FUNCTION_LINES} lines: {over}; split them into named steps")


# --------------------------------------------------------------------------- the checks can fail


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel in ("robots", "kinematics", "vpc", "executor", *[f"executor/{r}" for r in ROOMS]):
        (tmp_path / rel).mkdir(parents=True, exist_ok=True)
        (tmp_path / rel / "__init__.py").write_text("")
    for rel, text in files.items():
        (tmp_path / rel).write_text(text)
    return tmp_path


@pytest.mark.parametrize("rel, text", [
    ("robots/scene.py", "import kinematics.ik\n"),
    ("kinematics/ik.py", "def f():\n    from executor.sim import env\n"),  # function-level
    ("vpc/model.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from robots import panda\n"),
])
def test_a_layer_violation_is_found(tmp_path, rel, text):
    assert layer_violations(_tree(tmp_path, {rel: text}))


@pytest.mark.parametrize("rel, text", [
    ("executor/sim/env.py", "from executor.perception import localise\n"),
    ("executor/execution/pipeline.py", "def f():\n    from executor.app.viewer import save_replay\n"),
    ("executor/perception/localise.py", "from ..execution import contact\n"),  # relative
    ("executor/errors.py", "from executor.sim import env\n"),
])
def test_an_upward_room_import_is_found(tmp_path, rel, text):
    assert room_violations(_tree(tmp_path, {rel: text}))


def test_a_circle_is_found(tmp_path):
    root = _tree(tmp_path, {"executor/sim/a.py": "from executor.sim import b\n",
                            "executor/sim/b.py": "def f():\n    import executor.sim.a\n"})
    assert circles(import_graph(root)) == [["executor.sim.a", "executor.sim.b"]]
    assert not circles(import_graph(_tree(tmp_path, {"executor/sim/b.py": ""})))


def test_a_long_function_is_found(tmp_path):
    body = "def f():\n" + "    x = 1\n" * MAX_FUNCTION_LINES
    root = _tree(tmp_path, {"executor/sim/long.py": body, "robots/short.py": "def g():\n    pass\n"})
    assert long_functions(root) == {"executor/sim/long.py:f": MAX_FUNCTION_LINES + 1}
