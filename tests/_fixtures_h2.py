"""Shared fixtures of the code-generation tests (tests/test_codegen.py, tests/test_cli_codegen.py,
tests/test_casadi_version.py).

Regenerating every artifact's text (``codegen.expected_files``: the QPs, the TOPP, fifteen step
libraries) costs about 5 s of CPU. The tests need it once in a fresh process (no hidden state,
timestamps, dict order, ...) and otherwise read the texts of this process's artifacts (``check``,
``generate``, the manifest). :func:`regenerated` runs the one fresh-process regeneration per test
session and lets this process's artifacts take their texts from it, so nothing is generated twice.

:func:`two_processes_another_casadi`: two fresh processes started together on one cold build cache,
both pretending another casadi is installed, both wanting the smallest QP: the concurrent-build test
(one compiles, the other waits on the folder's lock) and the casadi-version tests (the QP compiles,
loads and solves without casadi; the TOPP refuses; ``--check`` warns) read the same two runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


def adopt_regeneration(folder: Path) -> int:
    """Give every registered artifact that has not produced its files yet the texts and formulation
    hash another process's ``codegen.generate(folder)`` wrote (exact bytes, decoded as written);
    the number of artifacts adopted. Artifacts absent from that manifest keep generating their own."""
    from opvc_codegen import codegen

    entries = json.loads((folder / codegen.MANIFEST).read_bytes())["artifacts"]
    adopted = 0
    for name, art in codegen.load_artifacts().items():
        entry = entries.get(name)
        if entry is None or art._files is not None:
            continue
        art._files = {fn: (folder / fn).read_bytes().decode("utf-8") for fn in entry["files"]}
        if art.formulation_hash is None:
            art.formulation_hash = entry["formulation_hash"]
        adopted += 1
    return adopted


@pytest.fixture(scope="session")
def regenerated(shared, tmp_path_factory):
    """The folder into which a fresh Python process wrote every artifact and the manifest
    (``codegen.generate``), once per session across xdist workers (``shared``); this process's
    artifacts adopt its texts (:func:`adopt_regeneration`). test_regeneration_is_byte_identical
    compares it with the committed generated/ byte for byte."""

    def make():
        out = tmp_path_factory.mktemp("fresh_regeneration")
        subprocess.run([sys.executable, "-c", f"from opvc_codegen.codegen import generate; generate({str(out)!r})"],
                       check=True, timeout=600)
        return str(out)

    folder = Path(shared("fresh_regeneration", make))
    adopt_regeneration(folder)
    return folder


#: the casadi version the processes of :func:`two_processes_another_casadi` pretend is installed
OTHER_CASADI = "3.9.7"

_ANOTHER_CASADI_SCRIPT = r"""
import json, sys
import casadi
casadi.__version__ = sys.argv[1]            # "another casadi is installed"
import numpy as np
import opvc_codegen.qp as qp
import opvc_codegen.qp_explicit as qp_explicit

def boom(*a, **k):
    raise AssertionError("the symbolic QP formulation was rebuilt at load")

qp.formulation = boom                      # loading must not touch the formulation
qp_explicit.build_explicit_solver = boom
from opvc_codegen import artifacts, codegen, topp_solvers
from opvc_runtime import OpvcSolver

out = {}
s = OpvcSolver(5)                          # the committed QP (the cold compile: about 2 s)
a = np.ones((5, 7))
out["qp"] = list(s.solve(a, np.zeros((5, 7)), np.zeros(5), 0.5, -np.ones(7), np.ones(7)))
out["qp_infeasible"] = list(s.solve(a, np.full((5, 7), 5.0), np.ones(5), 0.5, -np.ones(7), np.ones(7)))
out["qp_library_in_cache"] = str(s.library_path).startswith(sys.argv[2])
try:
    topp_solvers.ToppSolver(1000, "generated")
    out["topp"] = "loaded"
except artifacts.CasadiVersionError as e:
    out["topp"] = str(e)
warnings = []
out["check_problems"] = codegen.check(warnings=warnings)
out["check_warnings"] = warnings
print(json.dumps(out))
"""


@pytest.fixture(scope="session")
def two_processes_another_casadi(shared, tmp_path_factory):
    """Two fresh processes started together on one cold build cache (``OPVC_CACHE_DIR``), each
    with ``casadi.__version__`` patched to :data:`OTHER_CASADI` and the symbolic QP formulation
    booby-trapped before opvc is imported, each building, loading and solving the committed QP
    (n = 7, N = 5), trying the casadi-linked TOPP and running ``codegen.check``; once per session
    (``shared``). ``{"returncodes", "stderr", "outputs": [each one's JSON], "libraries": the
    cache's .so files, "leftovers": its .build-* folders}``, listed after both ended."""

    def make():
        cache = tmp_path_factory.mktemp("cold_cache")
        env = {**os.environ, "OPVC_CACHE_DIR": str(cache)}
        procs = [subprocess.Popen([sys.executable, "-c", _ANOTHER_CASADI_SCRIPT, OTHER_CASADI, str(cache)],
                                  env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for _ in range(2)]
        outs = [p.communicate(timeout=300) for p in procs]
        return {"returncodes": [p.returncode for p in procs], "stderr": [e for _, e in outs],
                "outputs": [json.loads(o.strip().splitlines()[-1]) if p.returncode == 0 else None
                            for p, (o, _) in zip(procs, outs)],
                "libraries": sorted(str(p.relative_to(cache)) for p in cache.rglob("*.so")),
                "leftovers": sorted(str(p.relative_to(cache)) for p in cache.rglob(".build-*"))}

    return shared("two_processes_another_casadi", make)
