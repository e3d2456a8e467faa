"""The CLI layer itself: lazy subcommands, global options, missing optional extras, --no-progress,
argparse only in kdfvote.cli, and the names kept when the commands and training moved."""

from __future__ import annotations

import ast
import logging
import subprocess
import sys
import textwrap

import pytest

from conftest import REPO, require

PACKAGE = REPO / "python" / "kdfvote"
HEAVY = ("torch", "torchvision", "cv2", "scipy", "trimesh", "onnx", "onnxruntime", "tqdm")


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    env_path = str(REPO / "python")
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"},
        timeout=300,
    )


class TestLazyLoading:
    @pytest.mark.parametrize("argv", [["--help"], ["--version"], []])
    def test_help_and_version_import_nothing_heavy(self, argv):
        r = _python(
            f"""
            import json, sys
            from kdfvote.cli import main
            rc = main({argv!r})
            heavy = sorted(m for m in sys.modules if m.split(".")[0] in {HEAVY!r})
            commands = sorted(m for m in sys.modules if m.startswith("kdfvote.cli."))
            print(json.dumps([rc, heavy, commands]))
            """
        )
        import json

        rc, heavy, commands = json.loads(r.stdout.strip().splitlines()[-1])
        assert rc == (0 if argv else 2), r.stderr
        assert heavy == []
        # only the wiring: no command's module is imported until it runs
        assert set(commands) <= {"kdfvote.cli.main", "kdfvote.cli._args", "kdfvote.cli._extras"}

    def test_a_command_imports_only_its_own_module(self):
        r = _python(
            """
            import sys
            from kdfvote.cli import main
            assert main(["demo", "--fields-only", "--size", "32", "--keypoints", "3"]) == 0
            print(sorted(m for m in sys.modules if m.startswith("kdfvote.cli.")))
            print(sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "cv2")))
            """
        )
        assert r.returncode == 0, r.stderr
        mods, heavy = r.stdout.strip().splitlines()[-2:]
        assert "kdfvote.cli.demo" in mods and "kdfvote.cli.train" not in mods
        assert heavy == "[]"

    def test_python_dash_m(self):
        for module in ("kdfvote", "kdfvote.cli"):
            r = subprocess.run(
                [sys.executable, "-m", module, "--version"],
                capture_output=True,
                text=True,
                cwd=REPO,
                env={"PYTHONPATH": str(REPO / "python"), "PATH": "/usr/bin:/bin"},
                timeout=120,
            )
            assert r.returncode == 0 and r.stdout.startswith("kdfvote "), r.stderr


class TestGlobalOptions:
    def test_quiet_and_debug_anywhere(self, capsys):
        from kdfvote.cli import main

        argv = ["demo", "--fields-only", "--size", "32", "--keypoints", "3", "--quiet", "--debug"]
        assert main(argv) == 0
        assert "median error" in capsys.readouterr().out

    def test_logging_goes_to_stderr_and_the_handler_is_removed(self, capsys, monkeypatch):
        from kdfvote.cli import demo as cli_demo
        from kdfvote.cli import main

        logger = logging.getLogger("kdfvote")
        before = list(logger.handlers)
        assert any(isinstance(h, logging.NullHandler) for h in before)  # the library's default

        def run(args):
            logging.getLogger("kdfvote.something").info("progress message")
            logging.getLogger("kdfvote.something").warning("a warning")
            print("the result")
            return 0

        monkeypatch.setattr(cli_demo, "run", run)
        assert main(["demo"]) == 0
        out, err = capsys.readouterr()
        assert out == "the result\n" and err == "progress message\na warning\n"
        assert main(["--quiet", "demo"]) == 0
        assert capsys.readouterr().err == "a warning\n"
        assert logger.handlers == before

    def test_bad_global_option_is_a_usage_error(self, capsys):
        from kdfvote.cli import main

        assert main(["--nope", "demo"]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("kdfvote: error:")


# command line, blocked modules, the message's extra. Every command that needs an extra says which.
MISSING = [
    (["train", "--steps", "1", "--out", "{tmp}/run", "--no-progress"], ["torch"], "torch"),
    # without torch the shipped model runs in onnxruntime: missing both, the onnx extra is named
    (["demo", "--n", "1", "--out", "{tmp}/d", "--no-progress"], ["torch", "onnxruntime"], "onnx"),
    (["demo", "--fields", "synthetic", "--out", "{tmp}/d.png"], ["cv2"], "geometry"),
    (["toy", "--n", "1", "--out", "{tmp}/toy", "--no-progress"], ["cv2"], "geometry"),
    (["toy-table", "--n", "1", "--no-progress"], ["cv2"], "geometry"),
    (
        ["toy-table", "--fields", "trained", "--distance", "a.pt", "--direction", "b.pt"],
        ["torch"],
        "torch",
    ),
    (["eval", "--bop", "{tmp}", "--fields", "gt", "--no-progress"], ["cv2"], "geometry"),
    (["eval", "x.pt", "--bop", "{tmp}", "--no-progress"], ["torch"], "torch"),
    (
        ["predict", "x.pt", "x.png", "--K", "500,500,320,240", "--out", "{tmp}/p"],
        ["cv2"],
        "geometry",
    ),
    (
        ["predict", "x.pt", "x.png", "--K", "500,500,320,240", "--out", "{tmp}/p"],
        ["torch"],
        "torch",
    ),
    (["predict", "x.onnx", "x.png", "--K", "500,500,320,240"], ["onnxruntime"], "onnx"),
    (["export", "x.pt", "--weights-only", "{tmp}/w.pt"], ["torch"], "torch"),
    (["export", "x.pt", "--onnx", "{tmp}/m.onnx"], ["onnx"], "export"),
]

BLOCK = """
import sys, json
from importlib.abc import MetaPathFinder

BLOCKED = set(json.loads(sys.argv[1]))

class Block(MetaPathFinder):
    # as if the modules were not installed: find_spec and import both fail
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, Block())
from kdfvote.cli import main
raise SystemExit(main(json.loads(sys.argv[2])))
"""


@pytest.mark.parametrize("argv, blocked, extra", MISSING, ids=lambda v: str(v)[:40])
def test_missing_extra_is_one_line(tmp_path, argv, blocked, extra):
    import json

    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    r = _python(BLOCK, json.dumps(blocked), json.dumps(argv))
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1, r.stderr
    assert len(err) == 1, r.stderr
    command = argv[0]
    assert err[0].startswith(f"kdfvote: error: 'kdfvote {command}"), err[0]
    assert err[0].endswith(f"pip install 'kdfvote[{extra}]'"), err[0]
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_missing_extra_deep_in_the_library_is_mapped(capsys, monkeypatch):
    # a module of an extra that only an import deep down finds missing: the same one line
    from kdfvote.cli import bench as cli_bench
    from kdfvote.cli import main

    def run(args):
        raise ModuleNotFoundError("No module named 'scipy'", name="scipy.spatial")

    monkeypatch.setattr(cli_bench, "run", run)
    assert main(["bench"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == "kdfvote: error: 'kdfvote bench' needs scipy: pip install 'kdfvote[geometry]'"


# the long commands and the smallest argument list each one parses
LONG = {
    "train": [],
    "eval": ["--bop", "root"],
    "predict": ["x.pt", "x.png", "--K", "1,1,1,1"],
    "toy": [],
    "toy-table": [],
    "demo": [],
    "export": ["x.pt"],
}


@pytest.mark.parametrize("command", sorted(LONG))
def test_no_progress_is_accepted(command):
    import importlib

    from kdfvote.cli._args import Parser
    from kdfvote.cli.main import COMMANDS

    if command == "train":
        require("torch")
    module = importlib.import_module(f"kdfvote.cli.{COMMANDS[command][0]}")
    p = Parser(prog=f"kdfvote {command}")
    module.add_arguments(p)
    assert p.parse_args(LONG[command]).progress in (True, None)  # None: train's "not given"
    assert p.parse_args([*LONG[command], "--no-progress"]).progress is False


def _imports(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):  # inside functions too
        if isinstance(node, ast.Import):
            names |= {a.name.partition(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.partition(".")[0])
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            names.add(str(node.args[0].value).partition(".")[0])
    return names


def test_argparse_only_in_the_cli_package():
    offenders = [
        str(path.relative_to(PACKAGE))
        for path in sorted(PACKAGE.rglob("*.py"))
        if "cli" not in path.relative_to(PACKAGE).parts[:1]
        and "argparse" in _imports(ast.parse(path.read_text(), str(path)))
    ]
    assert offenders == []
    assert (PACKAGE / "cli" / "main.py").exists() and not (PACKAGE / "cli.py").exists()


def test_library_modules_do_not_print():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "cli":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "print":
                offenders.append(f"{rel}:{node.lineno}")
    assert offenders == []


def test_public_names_kept():
    import kdfvote.cli as cli
    from kdfvote._usage import UsageError

    assert cli.UsageError is UsageError and cli.positive_int("3") == 3
    with pytest.raises(Exception, match="integer >= 1"):
        cli.positive_int("0")


def test_the_train_command_is_its_own_module():
    """``python -m kdfvote.cli.train`` / ``torchrun -m kdfvote.cli.train``: no ``kdfvote.train``
    alias is left (issue 19: no re-export-only modules)."""
    import importlib.util

    import kdfvote.cli.train as cli_train

    assert importlib.util.find_spec("kdfvote.train") is None
    for name in ("add_arguments", "config_from_args", "run", "main"):
        assert callable(getattr(cli_train, name)), name
