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
import importlib
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import kdfvote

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
    assert graph["kdfvote.voting._inputs"] <= {"kdfvote._checks", "kdfvote.voting.defaults"}
    assert graph["kdfvote._checks"] == set()
    assert graph["kdfvote.voting.defaults"] == set()


def test_backends_never_import_the_dispatcher():
    graph = import_graph()
    dispatcher = {"kdfvote.voting", "kdfvote.voting.dispatch"}
    for name in ("native", "reference", "torch_backend", "sampling", "direction", "_inputs"):
        assert not graph[f"kdfvote.voting.{name}"] & dispatcher, name


def _reexport_only(path: Path) -> bool:
    """True when a module's body is only a docstring, imports, ``__all__`` and a module
    ``__getattr__`` / ``__main__`` hook: a shim that forwards names defined elsewhere."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # the docstring
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if all(isinstance(t, ast.Name) and t.id in ("__all__", "_CLI_NAMES") for t in targets):
                continue
        if isinstance(node, ast.FunctionDef) and node.name in ("__getattr__", "__dir__"):
            continue
        if isinstance(node, ast.If):  # if TYPE_CHECKING: / if __name__ == "__main__":
            test = ast.unparse(node.test)
            if test in ("TYPE_CHECKING", "__name__ == '__main__'"):
                continue
        return False
    return True


def test_no_module_only_re_exports():
    """Issue 19: no module outside an ``__init__.py`` only forwards names from another (the old
    ``kdfvote.reference``, ``sampling``, ``direction``, ``axial``, ``train``)."""
    shims = [
        name
        for name, path in _modules(PACKAGE).items()
        if path.suffix == ".py" and path.name != "__init__.py" and path.name != "__main__.py"
        if _reexport_only(path)
    ]
    assert shims == []
    for gone in ("reference", "sampling", "direction", "axial", "train"):
        assert not (PACKAGE / f"{gone}.py").exists(), gone


def test_the_shim_detector_sees_a_shim(tmp_path):
    shim = tmp_path / "shim.py"
    shim.write_text('"""Doc."""\nfrom .x import a, b\n\n__all__ = ["a", "b"]\n', encoding="utf-8")
    real = tmp_path / "real.py"
    real.write_text("from .x import a\n\n\ndef f():\n    return a\n", encoding="utf-8")
    assert _reexport_only(shim) and not _reexport_only(real)


def test_top_level_exports_what_users_call():
    """``__all__`` is the user's API, typed, not a list of modules; the pipeline's names load
    on first use."""
    assert set(kdfvote.__all__) == {
        "Pose",
        "PoseEstimator",
        "VoteResult",
        "__version__",
        "pose_from_fields",
        "vote",
    }
    for name in kdfvote.__all__:
        assert not isinstance(getattr(kdfvote, name), types.ModuleType), name
    import kdfvote.pipeline as pipeline

    assert kdfvote.Pose is pipeline.Pose and kdfvote.PoseEstimator is pipeline.PoseEstimator
    assert kdfvote.pose_from_fields is pipeline.pose_from_fields
    assert kdfvote.vote is kdfvote.voting.vote and kdfvote.VoteResult is kdfvote.voting.VoteResult
    assert "PoseEstimator" in dir(kdfvote) and "geometry" in dir(kdfvote)
    geometry = importlib.import_module("kdfvote.geometry")  # subpackages stay importable
    assert kdfvote.geometry is geometry


def test_import_kdfvote_stays_light():
    """``from kdfvote import vote, PoseEstimator, Pose, pose_from_fields`` works, and a bare
    ``import kdfvote`` (or the vote) imports neither torch nor OpenCV."""
    code = textwrap.dedent(
        """
        import sys
        import kdfvote
        heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "cv2", "scipy"))
        assert heavy == [], heavy
        assert "kdfvote.pipeline" not in sys.modules
        from kdfvote import vote, PoseEstimator, Pose, pose_from_fields, VoteResult
        assert PoseEstimator.__module__ == "kdfvote.pipeline"
        try:
            kdfvote.no_such_name
        except AttributeError as e:
            assert "no_such_name" in str(e)
        else:
            raise AssertionError("no AttributeError")
        print("ok")
        """
    )
    env = dict(os.environ, PYTHONPATH=str(PACKAGE.parent))
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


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
