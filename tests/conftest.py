"""Test-suite settings and the expensive results several test modules read.

Hypothesis runs derandomized so that every run sees the same examples (the project promises the
same numbers run after run; a failing example reproduces exactly).

Each fixture here is an ordinary session fixture: built on first use in this process, never
mutated by a test (variants by ``dataclasses.replace``). The offline results are those of
:func:`opvc_codegen.pipeline.cached_offline` (per process), the cache the CLI's in-process
commands use, so ``main(["simulate", "cylinder", ...])`` in a test reuses the same offline result.

pytest-xdist is optional. With it (the README's ``-n 2 --dist loadgroup``) every worker builds what
its own tests read; a test that reads one of the costly fixtures of :data:`ONE_WORKER` joins that
fixture's ``xdist_group`` here, so one worker builds it.
"""

from hypothesis import settings

settings.register_profile("opvc", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("opvc")


import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import pytest  # noqa: E402


#: The costly session fixtures below and their xdist group: a test that reads one (directly or
#: through another fixture) and carries no xdist_group marker of its own joins the group of the
#: first it reads in this order, so under ``--dist loadgroup`` one worker builds the fixture.
ONE_WORKER = {
    "regenerated": "codegen",
    "two_processes_another_casadi": "codegen",
    "cylinder_reproduce": "cylinder_reproduce",
    "bench_cli": "bench",
    "circle_reproduce_of": "arm_reproduce",
    "zigzag_offline": "zigzag",
    "cylinder_toppra_fine": "cylinder_toppra",
    "cylinder_toppra_1000": "cylinder_toppra",
}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("xdist_group"):
            continue
        read = getattr(item, "fixturenames", ())
        group = next((g for f, g in ONE_WORKER.items() if f in read), None)
        if group:
            item.add_marker(pytest.mark.xdist_group(group))


# ----------------------------------------------------------------------------- offline results


@pytest.fixture(scope="session")
def cylinder_offline():
    """The built-in cylinder scenario's offline result (IK, nominal and true TOPP, regions); tests
    that change online keys use ``dataclasses.replace(offline, scenario=apply_overrides(...))`` on
    it and never mutate it."""
    from opvc_runtime.simulation.simulate import build_offline

    return build_offline("cylinder")


@pytest.fixture(scope="session")
def zigzag_offline():
    """The built-in zig-zag scenario's offline result (as ``cylinder_offline``)."""
    from opvc_runtime.simulation.simulate import build_offline

    return build_offline("zigzag")


@pytest.fixture(scope="session")
def synthetic_topp():
    """(robot with the TIGHT torque limits, the synthetic joint path, solve_topp(robot, jp,
    K=1000)) of tests/synthetic.py."""
    from opvc_codegen import topp
    from opvc_codegen.model import load_panda
    from synthetic import TIGHT, synthetic_path, with_limits

    robot = with_limits(load_panda(), TIGHT)
    jp = synthetic_path()
    return robot, jp, topp.solve_topp(robot, jp, K=1000)


@pytest.fixture(scope="session")
def cylinder_toppra_fine(cylinder_offline):
    """{"nominal": T, "true": T}: toppra (collocation) on the built-in cylinder's joint path and the
    nominal / true model's limits, refined to K = 4000 (:func:`opvc_codegen.toppra_ref.toppra_T`)."""
    from opvc_codegen.toppra_ref import toppra_T

    off = cylinder_offline
    return {"nominal": toppra_T(off.robot, off.joint_path, 4000)[0],
            "true": toppra_T(off.robot_true, off.joint_path, 4000)[0]}


@pytest.fixture(scope="session")
def cylinder_toppra_1000(cylinder_offline):
    """``get(which)``: (T, wall s) of toppra (collocation) on the built-in cylinder's joint path at
    K = 1000 (:func:`opvc_codegen.toppra_ref.toppra_T`, the call ``topp_solver.toppra_solve``
    makes) with the ``"nominal"`` or ``"true"`` model's limits, solved on first use."""
    from opvc_codegen.toppra_ref import toppra_T

    memo = {}

    def get(which):
        if which not in memo:
            robot = {"nominal": cylinder_offline.robot, "true": cylinder_offline.robot_true}[which]
            memo[which] = tuple(toppra_T(robot, cylinder_offline.joint_path, 1000))
        return memo[which]

    return get


# ----------------------------------------------------------------------------- closed-loop runs


@pytest.fixture(scope="session")
def cylinder_run(cylinder_offline):
    """``run(method, params=None)``: the SimResult of ``simulate(cylinder_offline, method, params)``
    on the scenario's plant, simulated on first use and kept. Never mutate a result."""
    from opvc_runtime.simulation.simulate import make_plant, simulate, validate_params

    memo = {}
    plant = []

    def run(method, params=None):
        key = (method, validate_params(method, params))
        if key not in memo:
            if not plant:
                plant.append(make_plant(cylinder_offline))
            memo[key] = simulate(cylinder_offline, method, key[1], plant=plant[0])
        return memo[key]

    return run


@pytest.fixture(scope="session")
def cylinder_reproduce(tmp_path_factory):
    """``opvc reproduce cylinder`` (every Table II row, results.json, table.md, figures): (output
    directory, the dict :func:`opvc_runtime.app.commands.reproduce` returns). Tests read its rows and
    its SimResults (``res["results"]``, labelled by row) and never write into the directory."""
    from opvc_runtime.app.commands import reproduce

    out = tmp_path_factory.mktemp("reproduce_cylinder")
    return out, reproduce("cylinder", out, progress=False, figures=True)


@pytest.fixture(scope="session")
def zigzag_reproduce(zigzag_offline):
    """``opvc reproduce zigzag`` without output files (its offline result is ``zigzag_offline``)."""
    from opvc_runtime.app.commands import reproduce

    return reproduce("zigzag", None, progress=False, figures=False)


@pytest.fixture(scope="session")
def circle_reproduce_of(tmp_path_factory):
    """``get(name)``: ``opvc reproduce <name>`` (``ur5_circle``, ``xarm7_circle``; results.json and
    table.md, no figures), run on first use: (output directory, the dict
    :func:`opvc_runtime.app.commands.reproduce` returns). test_any_arm checks its rows; test_step_arms's
    tests take its compiled PVC and OPVC runs."""
    from opvc_runtime.app.commands import reproduce

    memo = {}

    def get(name):
        if name not in memo:
            out = tmp_path_factory.mktemp(f"reproduce_{name}")
            memo[name] = out, reproduce(name, out, progress=False, figures=False)
        return memo[name]

    return get


@pytest.fixture(scope="session")
def bench_cli():
    """``opvc bench --json -n 200`` (QP, compiled step and whole runs, TOPP): ``{"rc": exit
    status, "stdout": its output}``."""
    from opvc_runtime.app.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["bench", "--json", "-n", "200"])
    return {"rc": rc, "stdout": buf.getvalue()}


# ----------------------------------------------------------------------------- code generation


@pytest.fixture(scope="session")
def regenerated(tmp_path_factory):
    """The folder into which a fresh Python process wrote every artifact and the manifest
    (``codegen.generate``: no hidden state, timestamps, dict order, ...);
    test_regeneration_is_byte_identical compares it with the committed generated/
    byte for byte."""
    out = tmp_path_factory.mktemp("fresh_regeneration")
    subprocess.run([sys.executable, "-c", f"from opvc_codegen.codegen import generate; generate({str(out)!r})"],
                   check=True, timeout=600)
    return out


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
def two_processes_another_casadi(tmp_path_factory):
    """Two fresh processes started together on one cold build cache (``OPVC_CACHE_DIR``), each
    with ``casadi.__version__`` patched to :data:`OTHER_CASADI` and the symbolic QP formulation
    booby-trapped before opvc is imported, each building, loading and solving the committed QP
    (n = 7, N = 5), trying the casadi-linked TOPP and running ``codegen.check``: the
    concurrent-build test (one compiles, the other waits on the folder's lock) and the
    casadi-version tests read the same two runs. ``{"returncodes",
    "stderr", "outputs": [each one's JSON], "libraries": the cache's .so files, "leftovers": its
    .build-* folders}``, listed after both ended."""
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
