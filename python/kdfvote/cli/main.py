"""``kdfvote``'s entry point: global options, lazy subcommands, errors as one line.

A subcommand's module (``kdfvote.cli.<name>``) is imported only when that subcommand runs, and it
imports the library (and so torch or OpenCV) only inside its ``add_arguments`` / ``run``: ``kdfvote
--help`` and ``kdfvote --version`` need nothing but NumPy. A command module has:

- ``EXTRAS``: the optional extras it always needs (checked before anything is imported);
- ``add_arguments(parser)``, ``run(args) -> int`` (the exit status).

Errors are one line on stderr, ``kdfvote: error: ...``: exit status 2 for a usage error (a bad
option or value: argparse's errors and :class:`UsageError`), 1 for a failure (a missing or corrupt
file, a missing optional extra, a run that failed). ``--debug`` (anywhere on the command line)
shows the traceback too. Library code logs (``logging.getLogger("kdfvote")``); the command sends
its INFO messages to stderr (``--quiet``: warnings only) and prints its results to stdout.
"""

from __future__ import annotations

import importlib
import logging
import sys
import traceback
from collections.abc import Sequence

from .._usage import UsageError
from . import _extras
from ._args import Parser

__all__ = ["COMMANDS", "build_parser", "main"]

# command -> (module under kdfvote.cli, one-line help). The help is here, not in the modules, so
# that ``kdfvote --help`` imports none of them.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (
        "demo",
        "the shipped swab network on held-out toy scenes: image -> fields -> vote -> pose "
        "(--fields synthetic: corrupted ground-truth fields of a rendered object)",
    ),
    "bench": ("bench", "quick timing of the native vote vs the NumPy reference"),
    "train": ("train", "train a KDF network (toy swab set or synthetic BOP renders)"),
    "toy": ("toy", "render samples of the swab-stick toy set to PNG"),
    "toy-table": (
        "toy_table",
        "the paper's Table I: distance vs direction voting on the swab set",
    ),
    "eval": ("eval", "evaluate a checkpoint on a BOP dataset (ADD(-S), 2D proj.)"),
    "predict": ("predict", "estimate poses in images with a checkpoint"),
    "export": ("export", "export a checkpoint to ONNX or to compact float16 weights"),
}

_GLOBAL_FLAGS = ("--debug", "--quiet", "-q")  # accepted anywhere on the command line


def build_parser() -> Parser:
    """The top-level parser: global options and the list of commands (whose own options are
    added only when one runs)."""
    from .. import __version__

    ap = Parser(
        prog="kdfvote",
        description="KDFNet distance voting and pose.",
        epilog="--debug (anywhere): show the traceback of an error; "
        "kdfvote COMMAND --help: the command's options",
    )
    ap.add_argument("--version", action="version", version=f"kdfvote {__version__}")
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error")
    ap.add_argument(
        "-q", "--quiet", action="store_true", help="no progress messages, only warnings and results"
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return ap


def _configure_logging(quiet: bool) -> tuple[logging.Handler, int]:
    """The package logger's messages to stderr, as plain lines; returns the handler and the
    logger's previous level (restored when the command ends)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger = logging.getLogger("kdfvote")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING if quiet else logging.INFO)
    return handler, level


def _run_command(name: str, argv: list[str]) -> int:
    module_name, help_text = COMMANDS[name]
    module = importlib.import_module(f"{__package__}.{module_name}")
    _extras.check(name, tuple(getattr(module, "EXTRAS", ())))
    p = Parser(
        prog=f"kdfvote {name}",
        description=help_text,
        epilog="--debug: show the traceback of an error",
    )
    try:
        module.add_arguments(p)
        return int(module.run(p.parse_args(argv)) or 0)
    except ModuleNotFoundError as e:
        missing = _extras.missing_extra(name, e)
        if missing is None:
            raise
        raise missing from e


def _run(argv: list[str]) -> int:
    if not argv:  # a bare ``kdfvote``: the usage line and the commands, not an error line
        build_parser().print_help(sys.stderr)
        return 2
    # the global options come before the command; the first other word is the command
    i = next((i for i, a in enumerate(argv) if not a.startswith("-")), len(argv))
    if i < len(argv) and argv[i] in COMMANDS and not {"-h", "--help", "--version"} & set(argv[:i]):
        build_parser().parse_args(argv[: i + 1])  # a bad global option is a usage error
        return _run_command(argv[i], argv[i + 1 :])
    build_parser().parse_args(argv)  # --help, --version, or a usage error (raised)
    return 2  # pragma: no cover - parse_args exits or raises above


def _one_line(e: BaseException) -> str:
    msg = str(e).strip() or type(e).__name__
    if isinstance(e, KeyError):
        msg = f"missing key {msg}"
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        msg = f"{e.filename}: {e.strerror}"
    lines = [ln.strip() for ln in msg.splitlines() if ln.strip()]
    return " ".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``kdfvote ...``; returns the exit status (0 ok, 1 failure, 2 usage error)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    quiet = "--quiet" in argv or "-q" in argv
    argv = [a for a in argv if a not in _GLOBAL_FLAGS]
    handler, level = _configure_logging(quiet)
    try:
        return _run(argv)
    except SystemExit as e:  # --help, --version, or a command's own exit
        if e.code is None or isinstance(e.code, int):
            return int(e.code or 0)
        print(f"kdfvote: error: {e.code}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("kdfvote: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if debug:
            traceback.print_exc()
        status = 2 if isinstance(e, UsageError) else 1
        print(f"kdfvote: error: {_one_line(e)}", file=sys.stderr)
        return status
    finally:  # main() may run many times in one process (the tests): one handler at a time
        logging.getLogger("kdfvote").removeHandler(handler)
        logging.getLogger("kdfvote").setLevel(level)
