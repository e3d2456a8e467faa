"""Functions that fit on a screen (issue 19 §5): none in ``python/kdfvote`` has more than
:data:`MAX_LINES` lines of code. A line of code is a line of the function's source, from its
``def`` to its last statement, that holds code: blank lines, comment-only lines and the
docstring do not count. Nested functions count in their enclosing function too."""

from __future__ import annotations

import ast
import io
import textwrap
import tokenize
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "kdfvote"

MAX_LINES = 80


def _code_lines(source: str) -> set[int]:
    """Line numbers (1-based) that hold a token other than a comment, newline or indent."""
    skip = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT}
    lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in skip and tok.type != tokenize.ENDMARKER:
            lines.update(range(tok.start[0], tok.end[0] + 1))
    return lines


def function_lengths(source: str) -> list[tuple[str, int, int]]:
    """(qualified name, first line, lines of code) of every function in ``source``."""
    tree = ast.parse(source)
    code = _code_lines(source)
    out: list[tuple[str, int, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                span = set(range(child.lineno, (child.end_lineno or child.lineno) + 1))
                body = child.body
                if (
                    body
                    and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)
                ):
                    doc = body[0]
                    span -= set(range(doc.lineno, (doc.end_lineno or doc.lineno) + 1))
                out.append((name, child.lineno, len(span & code)))
                visit(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(tree, "")
    return out


def long_functions(root: Path = PACKAGE, limit: int = MAX_LINES) -> list[str]:
    """``path:line name (n lines)`` for every function of the package over ``limit``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for name, line, n in function_lengths(path.read_text(encoding="utf-8")):
            if n > limit:
                found.append(f"{path.relative_to(root.parent)}:{line} {name} ({n} lines)")
    return found


def test_no_function_is_longer_than_a_screen():
    assert long_functions() == []


def test_the_count_leaves_out_docstrings_comments_and_blank_lines():
    src = textwrap.dedent(
        '''
        def f(x):
            """A docstring
            of three
            lines."""
            # a comment

            y = (x +
                 1)
            return y


        class C:
            def g(self):
                def h():
                    return 1
                return h
        '''
    )
    got = {name: n for name, _, n in function_lengths(src)}
    assert got == {"f": 4, "C.g": 4, "C.g.h": 2}  # f: def, y = (x +, 1), return
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    long_src = f"def long():\n{body}\n"
    assert [n for _, _, n in function_lengths(long_src)] == [MAX_LINES + 1]
