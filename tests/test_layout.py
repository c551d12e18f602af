"""Project layout rules: the offline side never imports the online side."""

import subprocess
import sys
from pathlib import Path

OFFLINE = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "opvc_codegen").glob("*.py")
                 if p.stem != "__init__")


def test_offline_never_imports_online():
    code = ("import importlib, sys\n"
            f"for m in {OFFLINE!r}:\n"
            "    importlib.import_module('opvc_codegen.' + m)\n"
            "bad = sorted(k for k in sys.modules if k.startswith('opvc_runtime'))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"offline modules imported {out.stdout.strip()}"
    assert "pipeline" in OFFLINE and "topp" in OFFLINE


def test_cli_starts_without_the_numerical_stack():
    """`opvc scenario show` and the one-line usage errors load neither CasADi, pinocchio, scipy nor
    DART (opvc_runtime's names are imported on first use): a fresh process, as a user starts it."""
    code = ("import sys\n"
            "from opvc_runtime.app.cli import main\n"
            "import opvc_runtime\n"
            "assert main(['scenario', 'show', 'cylinder']) == 0\n"
            "heavy = ('casadi', 'pinocchio', 'scipy', 'dartpy', 'matplotlib')\n"
            "print(','.join(sorted(k for k in sys.modules if k.split('.')[0] in heavy)), file=sys.stderr)\n"
            "assert opvc_runtime.OpvcSolver.__module__ == 'opvc_runtime.backend.qp_solver'\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "[path]" in out.stdout
    assert out.stderr.strip() == "", f"the CLI's start-up imported {out.stderr.strip()}"
