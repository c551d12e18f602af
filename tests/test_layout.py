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
