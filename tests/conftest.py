"""Test-suite settings and the expensive shared fixtures.

Hypothesis runs derandomized so that every run sees the same examples (the project promises the
same numbers run after run; a failing example reproduces exactly).

Session fixtures hold what several modules need and is costly to make (an offline pipeline, a
whole ``opvc reproduce``, the bench): built once per session, never mutated by a test (variants
by ``dataclasses.replace``). The offline results are those of
:func:`opvc_codegen.pipeline.cached_offline`, the cache the CLI's in-process commands use, so
``main(["simulate", "cylinder", ...])`` in a test reuses the same offline result.

With pytest-xdist (``--numprocesses 2`` in pyproject.toml) a session fixture is built by every worker that
needs it; the costly ones are therefore made once per session across workers (``shared``: a
file lock and a file in the session's common base directory; every offline case likewise), and
tests that read one module fixture carry an ``xdist_group`` (``--dist loadgroup``) so that one
worker builds it.
"""

from hypothesis import settings

settings.register_profile("opvc", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("opvc")


import contextlib  # noqa: E402
import fcntl  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402

import pytest  # noqa: E402


def pytest_addoption(parser, pluginmanager):
    """pytest-xdist is optional: without it (not installed, or ``-p no:xdist``) pyproject's
    ``--numprocesses 2 --dist loadgroup`` are accepted and ignored, and the suite runs in one
    process (slower, same tests)."""
    if pluginmanager.hasplugin("xdist"):
        return
    group = parser.getgroup("xdist", "pytest-xdist is not loaded: these options do nothing")
    group.addoption("--numprocesses", dest="numprocesses", default=None, metavar="N",
                    help="ignored (pytest-xdist is not loaded)")
    group.addoption("--dist", dest="dist", default="no", help="ignored (pytest-xdist is not loaded)")


def _session_root(tmp_path_factory):
    """The directory common to every xdist worker of this session (.../pytest-N; a worker's own
    basetemp is .../pytest-N/popen-gwK), or the basetemp without xdist."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


def _dumps(value) -> bytes:
    import pickle

    import casadi as ca

    with ca.global_pickle_context():  # CasADi expressions by CasADi's own serialisation
        return pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)


def _loads(data: bytes):
    import pickle

    import casadi as ca

    with ca.global_unpickle_context():
        return pickle.loads(data)


def _once(path, make, dumps, loads):
    """``make()`` stored at ``path`` by the first process that gets the file lock beside it; every
    process returns ``loads`` of the stored bytes, or the value it made itself."""
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.is_file():
            return loads(path.read_bytes())
        value = make()
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(dumps(value))
        os.replace(tmp, path)
        return value


@pytest.fixture(scope="session")
def shared(tmp_path_factory):
    """``shared(name, make, pickled=False)``: ``make()`` computed once per test session across all
    pytest-xdist workers - the first worker that asks computes it under a file lock in the
    session's common base directory, the others read the file (the xdist recipe); a JSON value,
    or with ``pickled`` any picklable one (CasADi and pinocchio objects included, bit for bit).
    Without xdist it is simply computed once."""
    root = _session_root(tmp_path_factory)
    memo = {}

    def get(name, make, pickled=False):
        if name not in memo:
            codec = (_dumps, _loads) if pickled else (lambda v: json.dumps(v).encode(), json.loads)
            memo[name] = _once(root / f"shared-{name}.{'pickle' if pickled else 'json'}", make, *codec)
        return memo[name]

    return get


@pytest.fixture(scope="session", autouse=True)
def offline_shared_across_workers(tmp_path_factory):
    """Every offline case (:func:`opvc_codegen.pipeline.cached_offline`, once per process) also
    once per session: the first xdist worker that needs a case computes it and pickles it under a
    file lock per case in the session's common base directory; another worker unpickles it
    (bit for bit the same result: CasADi expressions by CasADi's own serialisation, pinocchio
    models by theirs, arrays exactly). The key is the case's Scenario (online fields reset, as
    cached_offline keys it), the TOPP backend and the bytes of a URDF file it names."""
    import hashlib

    from opvc_codegen import pipeline

    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    root = _session_root(tmp_path_factory) / "offline"
    root.mkdir(exist_ok=True)
    compute = pipeline._offline_with

    def offline_with(scenario, backend):
        h = hashlib.sha256(f"{scenario!r}\0{backend}".encode())
        if scenario.urdf and os.path.isfile(scenario.urdf):  # (a missing one: the pipeline's error)
            with open(scenario.urdf, "rb") as fh:
                h.update(fh.read())
        return _once(root / f"{h.hexdigest()[:32]}.pickle", lambda: compute(scenario, backend),
                     _dumps, _loads)

    pipeline._offline_with = offline_with
    yield
    pipeline._offline_with = compute


@pytest.fixture(scope="session")
def bench_run(shared):
    """``opvc bench --json -n 200`` (QP, compiled step and whole runs, TOPP) run once per test
    session (across xdist workers: ``shared``): ``{"rc": exit status, "stdout": its output,
    "python_runs": {(method, params): SimResult}}``. ``python_runs``: the bench's Python-engine
    whole cylinder runs (``simulate(cylinder, method, params, plant=..., engine="python")``),
    recorded by a spy that returns the real results unchanged. Its readers are in xdist group
    "bench" (test_shared_fixtures)."""

    def run():
        from opvc_runtime.simulation import simulate as sim
        from opvc_runtime.app.cli import main

        real, runs = sim.simulate, {}

        def recording(offline, method, params=None, **kw):
            r = real(offline, method, params, **kw)
            if kw.get("engine") == "python" and offline.scenario.name == "cylinder":
                runs[method, r.params] = r
            return r

        buf = io.StringIO()
        sim.simulate = recording  # bench_step looks it up in its module at call time
        try:
            with contextlib.redirect_stdout(buf):
                rc = main(["bench", "--json", "-n", "200"])
        finally:
            sim.simulate = real
        return {"rc": rc, "stdout": buf.getvalue(), "python_runs": runs}

    return shared("bench_run", run, pickled=True)


@pytest.fixture(scope="session")
def bench_cli(bench_run):
    """``opvc bench --json -n 200`` run once per test session (``bench_run``): ``{"rc": exit
    status, "stdout": its output}``. The bench tests (CLI keys, step/sim sections, QP and TOPP
    sections) all read this one run."""
    return {"rc": bench_run["rc"], "stdout": bench_run["stdout"]}


@pytest.fixture(scope="session")
def cylinder_offline():
    """The built-in cylinder scenario's offline result (IK, nominal and true TOPP, regions), built
    once per test session; tests that change online keys use ``dataclasses.replace(offline,
    scenario=apply_overrides(...))`` on it and never mutate it."""
    from opvc_runtime.simulation.simulate import build_offline

    return build_offline("cylinder")


@pytest.fixture(scope="session")
def zigzag_offline():
    """The built-in zig-zag scenario's offline result, once per session (as ``cylinder_offline``)."""
    from opvc_runtime.simulation.simulate import build_offline

    return build_offline("zigzag")


@pytest.fixture(scope="session")
def cylinder_reproduce(tmp_path_factory, shared):
    """``opvc reproduce cylinder`` (every Table II row, results.json, table.md, figures) run once
    per session (across xdist workers: ``shared``): (output directory, the dict
    :func:`opvc_runtime.app.commands.reproduce` returns). Tests read its rows and its SimResults
    (``res["results"]``, labelled by row) and never write into the directory."""
    from opvc_runtime.app.commands import reproduce

    out = _session_root(tmp_path_factory) / "reproduce_cylinder"
    return out, shared("reproduce_cylinder", lambda: reproduce("cylinder", out, progress=False,
                                                                figures=True), pickled=True)


@pytest.fixture(scope="session")
def zigzag_reproduce(shared):
    """``opvc reproduce zigzag`` without output files, once per session (as above)."""
    from opvc_runtime.app.commands import reproduce

    return shared("reproduce_zigzag", lambda: reproduce("zigzag", None, progress=False, figures=False),
                  pickled=True)


@pytest.fixture(scope="session")
def circle_reproduce_of(tmp_path_factory, shared):
    """``get(name)``: ``opvc reproduce <name>`` (``ur5_circle``, ``xarm7_circle``; results.json and
    table.md, no figures) run once per session across xdist workers: (output directory, the dict
    :func:`opvc_runtime.app.commands.reproduce` returns). test_any_arm checks its rows; test_step's
    other-arm tests take its compiled PVC and OPVC runs."""
    from opvc_runtime.app.commands import reproduce

    def get(name):
        out = _session_root(tmp_path_factory) / f"reproduce_{name}"
        return out, shared(f"reproduce_{name}", lambda: reproduce(name, out, progress=False, figures=False),
                           pickled=True)

    return get


@pytest.fixture(scope="session")
def cylinder_run(cylinder_offline, cylinder_reproduce):
    """``run(method, params=None)``: the SimResult of ``simulate(cylinder_offline, method, params)``
    on the scenario's plant, once per session. A run ``opvc reproduce cylinder`` made with the
    same method and parameters *is* that run (same call, same numbers; its label is the row's);
    any other is simulated on first use and kept. Never mutate a result."""
    from opvc_runtime.simulation.simulate import make_plant, simulate, validate_params

    _, res = cylinder_reproduce
    memo = {(r.method, r.params): r for r in res["results"]}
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
def synthetic_topp(shared):
    """(robot with the TIGHT torque limits, the synthetic joint path, solve_topp(robot, jp,
    K=1000)) of tests/synthetic.py, solved once per session (across xdist workers: ``shared``)."""

    def make():
        from opvc_codegen import topp
        from opvc_codegen.model import load_panda
        from synthetic import TIGHT, synthetic_path, with_limits

        robot = with_limits(load_panda(), TIGHT)
        jp = synthetic_path()
        return robot, jp, topp.solve_topp(robot, jp, K=1000)

    return shared("synthetic_topp", make, pickled=True)
