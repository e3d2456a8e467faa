"""Imports inside ``python/kdfvote`` point one way: the module graph has no cycle.

The graph is built from the source by AST, not by importing it, and counts every ``import`` and
``from ... import`` wherever it stands: at module level, inside functions (the lazy imports that
keep heavy dependencies off ``import kdfvote``), under ``if TYPE_CHECKING``. A lazy import in a
cycle still ties two modules together, so it counts as much as an eager one. Relative imports are
resolved against the importing module's package; ``from pkg import name`` is an edge to
``pkg.name`` when that is a module of the package, else to ``pkg`` itself. A submodule's implicit
import of its parent packages is not an edge (a package importing its own submodules is the
normal way to re-export them).
"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "kdfvote"


def _modules(root: Path) -> dict[str, Path]:
    """Dotted name -> source file for every module under the package ``root`` (extension
    modules, which have no Python source, map to their binary and import nothing)."""
    out: dict[str, Path] = {}
    for path in root.rglob("*"):
        if "__pycache__" in path.parts or not path.is_file():
            continue
        rel = path.relative_to(root.parent)
        if path.suffix == ".py":
            parts = list(rel.with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
        elif path.suffix in (".so", ".pyd"):
            parts = [*rel.parts[:-1], path.name.split(".")[0]]
        else:
            continue
        out[".".join(parts)] = path
    return out


def _imports(module: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that ``module`` (source ``path``) imports anywhere in its body."""
    if path.suffix != ".py":
        return set()
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    targets: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                if node.level > 1:
                    base_parts = base_parts[: -(node.level - 1)]
                base = ".".join(base_parts)
                source = f"{base}.{node.module}" if node.module else base
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                targets.add(sub if sub in known else source)
    return {t for t in targets if t in known and t != module}


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package's modules it imports, for the package at ``root``."""
    mods = _modules(root)
    known = set(mods)
    return {name: _imports(name, path, known) for name, path in mods.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as ``[a, b, ..., a]``, or None when the graph is acyclic (iterative DFS)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    for start in sorted(graph):
        if state.get(start):
            continue
        path = [start]
        stack = [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_package_has_no_import_cycle():
    graph = import_graph()
    assert "kdfvote.voting" in graph and "kdfvote._core" in graph  # the walk found the package
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_vote_leaf_imports_only_the_checks():
    graph = import_graph()
    assert graph["kdfvote.voting._inputs"] <= {"kdfvote._checks"}
    assert graph["kdfvote._checks"] == set()


def test_backends_never_import_the_dispatcher():
    graph = import_graph()
    dispatcher = {"kdfvote.voting", "kdfvote.voting.dispatch"}
    for name in ("native", "reference", "torch_backend", "sampling", "direction", "_inputs"):
        assert not graph[f"kdfvote.voting.{name}"] & dispatcher, name


def _write(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text), encoding="utf-8")
    return root / "pkg"


def test_detects_a_cycle_through_a_function_level_import(tmp_path):
    pkg = _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from .b import g\n",
            "pkg/b.py": "def g():\n    from . import a\n    return a\n",
            "pkg/c.py": "import pkg.a\n",
        },
    )
    graph = import_graph(pkg)
    assert graph["pkg.b"] == {"pkg.a"}  # `from . import a` is an edge to the submodule
    assert graph["pkg.c"] == {"pkg.a"}
    assert find_cycle(graph) in (["pkg.a", "pkg.b", "pkg.a"], ["pkg.b", "pkg.a", "pkg.b"])


def test_resolves_relative_imports_in_subpackages(tmp_path):
    pkg = _write(
        tmp_path,
        {
            "pkg/__init__.py": "from .sub import f\n",
            "pkg/util.py": "X = 1\n",
            "pkg/sub/__init__.py": "from .mod import f\n",
            "pkg/sub/mod.py": (
                "from ..util import X\nfrom .. import util\nfrom . import other\n"
                "import numpy\n\ndef f():\n    from pkg import sub\n    return sub\n"
            ),
            "pkg/sub/other.py": "from .. import X_NOT_A_MODULE\n",
        },
    )
    graph = import_graph(pkg)
    assert graph["pkg"] == {"pkg.sub"}
    assert graph["pkg.sub"] == {"pkg.sub.mod"}
    assert graph["pkg.sub.mod"] == {"pkg.util", "pkg.sub.other", "pkg.sub"}
    assert graph["pkg.sub.other"] == {"pkg"}  # a name from the package's __init__
    # pkg.sub -> pkg.sub.mod -> pkg.sub (the lazy `from pkg import sub`)
    assert find_cycle(graph) == ["pkg.sub", "pkg.sub.mod", "pkg.sub"]


def test_an_acyclic_graph_has_no_cycle():
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"a"}}) == ["a", "a"]
