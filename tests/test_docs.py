"""Every code block of README.md and docs/*.md runs (issue 10: docs that run).

How a Markdown file's fenced blocks are treated:

- ```python blocks run in order, in one namespace per file, in a temporary working directory.
- ```bash blocks: each command (``\\`` continues a line, ``#`` starts a comment) that starts with
  ``kdfvote`` or ``python -m kdfvote`` runs in a subprocess in that same directory, so a later
  Python block can read what it wrote. The docs give such commands small options (seconds, not
  hours). Install and build commands are not run: they must start with a word of ``NOT_RUN``,
  which says why and where they are exercised instead. Anything else in a bash block fails.
- ```text blocks are output or listings and are not run. A fence of any other language (or none)
  fails, so that nothing a reader may copy goes untested.
- Paths ``data/lmo`` and ``data/tod`` are the real LM-O / TOD samples in ``../shared/data``
  (``conftest.DATA``): a file whose blocks use them gets ``data`` linked to that folder, and
  skips (fails in CI) without it, through ``conftest.require_data``.
- A block right after the line ``<!-- docs-test: needs swab.pt -->`` needs the shipped swab model
  (``SWAB_MODEL``). It runs in its own test, on its own (fresh namespace and directory, so it must
  be self-contained), and is skipped only while ``SWAB_MODEL_MISSING``.

A failing block fails the test with the file, the block number (1-based, counting every fence in
the file) and its first line.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest

import kdfvote

from conftest import DATA, REPO, require, require_data

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

#: The swab model the lead ships in the package. Blocks marked ``needs swab.pt`` are skipped
#: while it is missing, and run (so they can fail) as soon as it is there.
SWAB_MODEL = Path(kdfvote.__file__).resolve().parent / "pretrained" / "swab.pt"
SWAB_MODEL_MISSING = not SWAB_MODEL.is_file()
NEEDS_SWAB = re.compile(r"^<!--\s*docs-test:\s*needs swab\.pt\s*-->\s*$")

#: Commands in bash blocks that are shown but not run, with the reason.
NOT_RUN = {
    "pip": "installs packages: the wheel's install is tested by tests/test_wheel.py in a fresh "
    "venv, the editable install by make / .ci/run",
    "make": "runs the build and the whole suite, this file included (.ci/run)",
    "cargo": "the Rust build and tests, run by make test / .ci/run",
    "maturin": "builds the wheel, exercised by tests/test_wheel.py",
    "torchrun": "launches multi-process training, not for a test run",
}

#: Documents that other branches add; links to them may dangle until they land.
PENDING: set[str] = set()

LANGUAGES = ("python", "bash", "text")
FENCE = re.compile(r"^```(.*)$")
TIMEOUT_S = 300


@dataclass(frozen=True)
class Block:
    doc: Path
    number: int  # 1-based, over every fence of the file
    line: int  # line of the opening fence, 1-based
    lang: str
    source: str
    needs_swab: bool

    @property
    def where(self) -> str:
        first = next((ln for ln in self.source.splitlines() if ln.strip()), "")
        return f"{_rel(self.doc)} block {self.number} (line {self.line}: {first.strip()[:70]!r})"


def _rel(doc: Path) -> str:
    return doc.relative_to(REPO).as_posix() if doc.is_relative_to(REPO) else doc.name


def parse_blocks(doc: Path) -> list[Block]:
    """The fenced blocks of a Markdown file; raises ValueError on an unclosed fence."""
    lines = doc.read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start = i
        j = start - 1
        while j >= 0 and not lines[j].strip():
            j -= 1
        needs_swab = j >= 0 and bool(NEEDS_SWAB.match(lines[j].strip()))
        i += 1
        body = []
        while i < len(lines) and lines[i].rstrip() != "```":
            body.append(lines[i])
            i += 1
        if i == len(lines):
            raise ValueError(f"{_rel(doc)} line {start + 1}: unclosed code fence")
        blocks.append(
            Block(
                doc,
                len(blocks) + 1,
                start + 1,
                m.group(1).strip(),
                "\n".join(body) + "\n",
                needs_swab,
            )
        )
        i += 1
    return blocks


def shell_commands(block: Block) -> list[str]:
    """The commands of a bash block: continuation lines joined, comments and blanks dropped."""
    cmds, cur = [], ""
    for raw in block.source.splitlines():
        line = raw.rstrip()
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        cur += line
        if cur.strip() and not cur.strip().startswith("#"):
            cmds.append(cur.strip())
        cur = ""
    if cur.strip():
        cmds.append(cur.strip())
    return cmds


def classify(cmd: str) -> tuple[str, list[str] | str]:
    """("run", argv) for a kdfvote command, ("skip", reason) for NOT_RUN, ("bad", why)."""
    words = shlex.split(cmd, comments=True)
    if any(w in ("&&", "||", "|", ";", ">", ">>", "<") for w in words):
        return "bad", "shell operators: write one command per line"
    if words and words[0] in NOT_RUN:
        return "skip", NOT_RUN[words[0]]
    if words and words[0] == "kdfvote":
        return "run", [sys.executable, "-m", "kdfvote", *words[1:]]
    if (
        len(words) >= 3
        and words[:2] == ["python", "-m"]
        and (words[2] == "kdfvote" or words[2].startswith("kdfvote."))
    ):
        return "run", [sys.executable, "-m", *words[2:]]
    return "bad", f"neither a kdfvote command nor one of NOT_RUN ({', '.join(NOT_RUN)})"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    src = str(Path(kdfvote.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p)
    return env


def run_block(block: Block, namespace: dict) -> None:
    """Run one block in the current directory; pytest.fail naming the block if it fails."""
    if block.lang == "python":
        try:
            exec(compile(block.source, block.where, "exec"), namespace)
        except Exception as e:
            tb = traceback.format_exc(limit=-4)
            pytest.fail(f"{block.where} raised {type(e).__name__}: {e}\n{tb}", pytrace=False)
    elif block.lang == "bash":
        for cmd in shell_commands(block):
            kind, what = classify(cmd)
            if kind == "bad":
                pytest.fail(f"{block.where}: {cmd!r}: {what}", pytrace=False)
            if kind == "skip":
                continue
            try:
                out = subprocess.run(
                    what, capture_output=True, text=True, env=_env(), timeout=TIMEOUT_S
                )
            except subprocess.TimeoutExpired:
                pytest.fail(f"{block.where}: {cmd!r} ran past {TIMEOUT_S} s", pytrace=False)
            if out.returncode != 0:
                tail = (out.stdout + out.stderr)[-3000:]
                pytest.fail(
                    f"{block.where}: {cmd!r} exited {out.returncode}:\n{tail}", pytrace=False
                )


def _needs_data(blocks: list[Block]) -> list[str]:
    text = "".join(b.source for b in blocks if b.lang in ("python", "bash"))
    return [name for name in ("lmo", "tod", "backgrounds") if f"data/{name}" in text]


def _prepare(blocks: list[Block], tmp_path: Path, monkeypatch) -> None:
    for module in ("torch", "cv2", "scipy", "trimesh"):  # the docs assume kdfvote[all]
        require(module)
    datasets = _needs_data(blocks)
    for name in datasets:
        require_data(name)
    if datasets:
        (tmp_path / "data").symlink_to(DATA, target_is_directory=True)
    monkeypatch.chdir(tmp_path)


ALL_BLOCKS = [b for doc in DOCS for b in parse_blocks(doc)]
SWAB_BLOCKS = [b for b in ALL_BLOCKS if b.needs_swab]


def _runnable(doc: Path) -> list:
    return [b for b in parse_blocks(doc) if not b.needs_swab and b.lang in ("python", "bash")]


@pytest.mark.parametrize("doc", [d for d in DOCS if _runnable(d)], ids=_rel)
def test_doc_blocks_run(doc: Path, tmp_path: Path, monkeypatch) -> None:
    """Every python and bash block of the file, in order, except those that need swab.pt
    (files with none, e.g. docs/speed.md's benchmark commands, have nothing to run)."""
    blocks = _runnable(doc)
    _prepare(blocks, tmp_path, monkeypatch)
    namespace: dict = {"__name__": "__docs__"}
    for block in blocks:
        run_block(block, namespace)


@pytest.mark.skipif(SWAB_MODEL_MISSING, reason=f"the shipped swab model is missing: {SWAB_MODEL}")
@pytest.mark.parametrize("block", SWAB_BLOCKS, ids=lambda b: f"{_rel(b.doc)}-{b.number}")
def test_swab_model_blocks_run(block: Block, tmp_path: Path, monkeypatch) -> None:
    """The blocks that use the shipped swab model, each on its own."""
    _prepare([block], tmp_path, monkeypatch)
    run_block(block, {"__name__": "__docs__"})


def test_blocks_are_runnable_or_output() -> None:
    """Every fence is python, bash or text; every bash command is run or explicitly not run."""
    problems = []
    for block in ALL_BLOCKS:
        if block.lang not in LANGUAGES:
            problems.append(
                f"{block.where}: fence language {block.lang!r}, expected one of {LANGUAGES}"
            )
        if block.lang == "bash":
            problems += [
                f"{block.where}: {c!r}: {classify(c)[1]}"
                for c in shell_commands(block)
                if classify(c)[0] == "bad"
            ]
    for doc in DOCS:
        for n, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            if re.match(r"^\s+```", line):
                problems.append(f"{_rel(doc)} line {n}: indented code fence (not run)")
    assert not problems, "\n".join(problems)
    assert SWAB_BLOCKS, "no block is marked as needing swab.pt (the quickstart's demo is)"


def _slug(heading: str, seen: dict[str, int]) -> str:
    """GitHub's anchor for a heading."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
    n = seen.get(s, 0)
    seen[s] = n + 1
    return s if n == 0 else f"{s}-{n}"


def _anchors(doc: Path) -> set[str]:
    seen: dict[str, int] = {}
    text = re.sub(r"(?ms)^```.*?^```", "", doc.read_text(encoding="utf-8"))
    return {_slug(m.group(1), seen) for m in re.finditer(r"(?m)^#{1,6} (.+)$", text)}


def test_links_resolve() -> None:
    """Relative links and images point at files (and headings) that exist."""
    problems = []
    for doc in DOCS:
        text = re.sub(r"(?ms)^```.*?^```", "", doc.read_text(encoding="utf-8"))
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"^[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (doc.parent / path).resolve() if path else doc
            rel = dest.relative_to(REPO).as_posix() if dest.is_relative_to(REPO) else str(dest)
            if not dest.exists():
                if rel not in PENDING:
                    problems.append(f"{_rel(doc)}: link to missing {target}")
                continue
            if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                problems.append(f"{_rel(doc)}: link to missing heading {target}")
    assert not problems, "\n".join(problems)


def test_readme_shape() -> None:
    """The README stays short and keeps the section the lead fills in, after the quickstart."""
    readme = REPO / "README.md"
    size = len(readme.read_bytes())
    assert size <= 12 * 1024, f"README.md is {size} bytes; move detail to docs/ (12 KB at most)"
    headings = re.findall(
        r"(?m)^## (.+)$", re.sub(r"(?ms)^```.*?^```", "", readme.read_text(encoding="utf-8"))
    )
    assert "The trained swab model" in headings
    assert headings[headings.index("The trained swab model") - 1] == "Quickstart"


def test_a_failing_block_names_its_file_and_number(tmp_path: Path) -> None:
    """The harness itself: a broken example fails with the file, block number and line."""
    doc = tmp_path / "broken.md"
    doc.write_text(
        "# t\n\n```python\nx = 1\n```\n\ntext\n\n```python\ny = x + undefined\n```\n"
        "\n```bash\nkdfvote no-such-command\n```\n",
        encoding="utf-8",
    )
    blocks = parse_blocks(doc)
    namespace: dict = {}
    run_block(blocks[0], namespace)
    with pytest.raises(pytest.fail.Exception, match=r"broken\.md block 2 \(line 9: 'y = x"):
        run_block(blocks[1], namespace)
    with pytest.raises(pytest.fail.Exception, match=r"broken\.md block 3 .*exited 2"):
        run_block(blocks[2], namespace)


def _section_first_command(doc: Path, heading: str) -> str:
    """The first command of the first bash block under ``## heading`` of ``doc``."""
    lines = doc.read_text(encoding="utf-8").splitlines()
    start = lines.index(f"## {heading}") + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("## ")), len(lines))
    for block in parse_blocks(doc):
        if start < block.line <= end and block.lang == "bash":
            return shell_commands(block)[0]
    raise AssertionError(f"{_rel(doc)}: no bash block under '## {heading}'")


def _dry_run(target: str, **variables: str) -> str:
    """What ``make -n TARGET`` would run from a fresh clone (venvs that do not exist yet)."""
    args = [f"{k}={v}" for k, v in variables.items()]
    out = subprocess.run(
        ["make", "-n", "--no-print-directory", "-C", str(REPO), target, *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_readme_commands_set_themselves_up(tmp_path: Path) -> None:
    """Issue 19 §1: the Quickstart's first command sets up and runs the demo, and the Tests
    section's sets up and runs the whole suite, each from a fresh clone; the README shows them
    as the Makefile runs them."""
    readme = REPO / "README.md"
    assert _section_first_command(readme, "Quickstart") == "make demo"
    assert _section_first_command(readme, "Tests") == "make test"
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    demo = _dry_run("demo", DEMO_VENV=str(tmp_path / "demo-venv"))
    venv = str(tmp_path / "demo-venv")
    assert f"python3 -m venv {venv}" in demo
    assert f'{venv}/bin/python -m pip install -q -e ".[onnx]"' in demo
    assert demo.strip().splitlines()[-1] == f"{venv}/bin/kdfvote demo"
    assert "torch" not in demo  # inference needs no torch
    test = _dry_run("test", VENV=str(tmp_path / "venv"))
    venv = str(tmp_path / "venv")
    assert (
        f"python3 -m venv {venv}" in test
        and f'{venv}/bin/python -m pip install -q -e ".[dev]"' in test
    )
    assert (
        "cargo test" in test and test.strip().splitlines()[-1] == f"{venv}/bin/python -m pytest -q"
    )
