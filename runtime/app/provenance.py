"""Where a stored result came from: the command line and the commit, written at the top of every
markdown table the commands write (``table.md`` of ``opvc reproduce``, ``summary.md`` of
``opvc sweep``), so that a table copied into ``docs/results/`` can be traced and re-made."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

_REPO = Path(__file__).resolve().parents[2]


def command_line(argv: list[str] | None = None) -> str:
    """The command as a user would type it again: ``opvc ARGS`` for the console script, else the
    interpreter's arguments."""
    argv = list(sys.argv if argv is None else argv)
    name = Path(argv[0]).name if argv else ""
    if name == "opvc":
        return shlex.join(["opvc", *argv[1:]])
    if name.startswith("python"):  # an interpreter's own command line
        return shlex.join(["python", *argv[1:]])
    return shlex.join(["python", *argv])


def commit() -> str:
    """``git describe``-like: the checkout's commit, ``+dirty`` when tracked files other than the
    stored results differ from it; ``unknown`` outside a git checkout (an installed wheel)."""
    def git(*args: str) -> str | None:
        try:
            proc = subprocess.run(["git", "-C", str(_REPO), *args], capture_output=True, text=True,
                                  timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return proc.stdout.strip() if proc.returncode == 0 else None

    sha = git("rev-parse", "--short=12", "HEAD")
    if not sha:
        return "unknown"
    # the stored results themselves (docs/results/, the figures beside them) are outputs, not code
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)docs/results",
                ":(exclude)docs/*.png")
    return sha + ("+dirty" if dirty else "")


def header(argv: list[str] | None = None) -> str:
    """The first line of a stored table: the command that made it and the commit it ran at."""
    return f"_Produced by `{command_line(argv)}` at commit {commit()}._\n\n"
