"""Build the release files: the manylinux_2_17 abi3 wheel and the sdist (``make wheel``, ``make
sdist``; ``tests/test_wheel.py`` runs this same script).

    python tools/build_dist.py wheel --out dist   # maturin --zig, checked with auditwheel show
    python tools/build_dist.py sdist --out dist

The wheel is linked with zig (``ziglang`` from PyPI) against glibc 2.17, so it installs on any
x86-64 (or aarch64) Linux with glibc >= 2.17 (manylinux2014: CentOS 7, Ubuntu 14.04 and later),
whatever glibc the build machine has. ``auditwheel show`` must agree, else the build fails.
Needs maturin, ziglang and auditwheel (the ``test`` extra) in this Python, and cargo.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COMPATIBILITY = "manylinux2014"  # = manylinux_2_17
MAX_GLIBC = (2, 17)


def _env() -> dict[str, str]:
    # maturin finds zig as `python3 -m ziglang`: make that this interpreter's.
    bindir = str(Path(sys.executable).parent)
    return {**os.environ, "PATH": os.pathsep.join([bindir, os.environ.get("PATH", "")])}


def _maturin(*args: str, out: Path, pattern: str) -> Path:
    for old in out.glob(pattern):  # one result per run: the one this run made
        old.unlink()
    subprocess.run(
        [sys.executable, "-m", "maturin", *args, "--out", str(out)],
        cwd=REPO,
        env=_env(),
        check=True,
    )
    (made,) = out.glob(pattern)
    return made


def audit(wheel: Path) -> str:
    """The platform tag ``auditwheel show`` finds the wheel consistent with; raises unless it is
    manylinux_2_17 or older."""
    res = subprocess.run(
        [sys.executable, "-m", "auditwheel", "show", str(wheel)],
        capture_output=True,
        text=True,
        check=True,
    )
    text = " ".join(res.stdout.split())
    m = re.search(r'consistent with the following platform tag: "([^"]+)"', text)
    if m is None:
        raise SystemExit(f"auditwheel show: no platform tag in its output:\n{res.stdout}")
    tag = m.group(1)
    v = re.match(r"manylinux_(\d+)_(\d+)_", tag)
    if v is None or (int(v.group(1)), int(v.group(2))) > MAX_GLIBC:
        raise SystemExit(f"{wheel.name}: auditwheel says {tag}, expected manylinux_2_17 or older")
    if "manylinux_2_17" not in wheel.name:
        raise SystemExit(f"{wheel.name}: not tagged manylinux_2_17")
    return tag


def build_wheel(out: Path) -> Path:
    args = ("build", "--release", "--zig", "--compatibility", COMPATIBILITY)
    wheel = _maturin(*args, out=out, pattern="kdfvote-*.whl")
    print(f"{wheel}\nauditwheel show: consistent with {audit(wheel)}")
    return wheel


def build_sdist(out: Path) -> Path:
    sdist = _maturin("sdist", out=out, pattern="kdfvote-*.tar.gz")
    print(sdist)
    return sdist


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=["wheel", "sdist"])
    p.add_argument("--out", type=Path, default=REPO / "dist")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    (build_wheel if args.what == "wheel" else build_sdist)(args.out.resolve())
    return 0


if __name__ == "__main__":
    sys.exit(main())
