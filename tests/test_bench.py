"""`opvc bench`'s QP and TOPP sections (the session's one bench run, conftest.bench_cli)."""

import numpy as np
import pytest

pytestmark = [pytest.mark.codegen, pytest.mark.dart, pytest.mark.slow]


def test_bench_smoke(bench_cli):
    """The QP section of the session's `opvc bench --json -n 200` (conftest.bench_cli)."""
    import json

    from opvc_runtime.app.bench import format_bench

    r = json.loads(bench_cli["stdout"])["qp"]
    text = format_bench({"qp": r})
    assert "generated C" in text and "reference / C" in text
    for k in ("c_median_us", "c_p99_us", "python_call_median_us", "python_call_p99_us", "reference_median_us",
              "reference_p99_us", "reference_over_c_median", "python_over_c_median"):
        assert r[k] > 0, k


def test_bench_c_program_solves_the_ctypes_problems(bench_cli):
    """The C timing program of the session's bench run links the library the controller loads:
    its sum of x over the n = 200 timed instances equals, bit for bit, the same sum of
    OpvcSolver's (ctypes) solves, and so does the infeasible count."""
    import json

    from opvc_runtime.app.bench import make_instances, split_instance
    from opvc_runtime.backend.qp_solver import OpvcSolver

    r = json.loads(bench_cli["stdout"])["qp"]
    assert r["n"] == 200
    solver = OpvcSolver(r["N"])
    total, infeasible = 0.0, 0
    for row in make_instances(r["N"], 1000)[:r["n"]]:
        x, status = solver.solve(*split_instance(row, r["N"]))
        total += x
        infeasible += status == "infeasible"
    assert r["c_checksum"] == total
    assert r["infeasible_fraction"] == infeasible / r["n"] and infeasible > 0


def test_bench_step_records_the_states_it_times(bench_cli):
    """Each step entry of the session's bench (n = 200, so n_python = 200 too) times the first
    200 states of the method's compiled cylinder run (a run is thousands of steps long); a
    re-planning step's entry times every step of its run."""
    import json

    from opvc_runtime.app.bench import REPLAN_BENCH_METHODS

    out = json.loads(bench_cli["stdout"])
    for label, st in out["step"].items():
        if label in REPLAN_BENCH_METHODS:  # its whole closed-loop run: the steps with a re-plan come late
            assert st["states"] == round(out["sim"][label]["simulated_s"] * 1000) - 500, label
        else:
            assert st["states"] == st["n"] == 200, label
        assert out["sim"][label]["simulated_s"] > 1.0, label


def test_bench_topp_keys(bench_cli):
    """The TOPP section of the session's `opvc bench --json -n 200` (conftest.bench_cli)."""
    import json

    out = json.loads(bench_cli["stdout"])["topp"]
    assert out["K"] == 1000  # the committed TOPP library's grid (tests/test_topp_codegen.py K)
    for key in ("generated_s", "reference_s", "toppra_s", "T_generated", "T_reference", "T_toppra"):
        assert key in out and np.isfinite(out[key])
    assert out["T_generated"] == pytest.approx(out["T_reference"], rel=1e-6)
    assert out["T_generated"] == pytest.approx(out["T_toppra"], rel=1e-3)
    be = out["backends"]
    assert set(be) == {"generated", "fatrop", "tridiag", "toppra"}
    for name, v in be.items():
        assert v["cold_s"] > 0 and v["end_to_end_s"] > 0 and np.isfinite(v["T"]), name
        assert v["T"] == pytest.approx(out["T_reference"], rel=1e-6 if name != "toppra" else 1e-3)
    assert be["tridiag"]["warm_s"] > 0 and be["tridiag"]["iterations"] > 0
    assert be["toppra"]["warm_s"] is None and be["fatrop"]["warm_s"] is None
    sc = out["scaling"]
    assert [r["K"] for r in sc] == [250, 500, 1000, 2000, 4000, 8000]
    assert all(r["backend"] == "tridiag" and r["cold_s"] > 0 and r["iterations"] > 0 for r in sc)


def test_bench_experiment_section(bench_cli):
    """The experiment section of the session's `opvc bench --json -n 200` (a short bench: one
    repeat, the Python engine on EXPERIMENT_SHORT_PYTHON_METHODS only): per method, the compiled
    step's whole cylinder_experiment run and, where run, the Python engine's, with the same
    status (the plant saturates: a run compared by status and properties, tests/contract.py;
    test_step compares whole runs); every realtime factor positive; format_bench prints a row
    per method."""
    import json

    from opvc_runtime.app.bench import (EXPERIMENT_SCENARIO, EXPERIMENT_SHORT_PYTHON_METHODS, STEP_BENCH_METHODS,
                                    format_bench)

    ex = json.loads(bench_cli["stdout"])["experiment"]
    assert ex["scenario"] == EXPERIMENT_SCENARIO == "cylinder_experiment" and ex["repeats"] == 1
    assert set(ex["methods"]) == set(STEP_BENCH_METHODS)
    finished = 0
    for label, e in ex["methods"].items():
        assert e["c_realtime_factor"] > 0 and e["c_loop_realtime_factor"] > 0 and e["c_wall_s"] > 0, label
        assert e["simulated_s"] > 1.0, label
        finished += e["c_T"] is not None
        if label in EXPERIMENT_SHORT_PYTHON_METHODS:
            assert e["python_realtime_factor"] > 0 and e["c_over_python"] > 0, label
            assert e["python_status"] == e["c_status"], label
            assert e["c_T"] is not None and e["python_T"] is not None, label  # adaptive reaches s = 1
        else:
            assert e["python_realtime_factor"] is None and e["python_T"] is None, label
    assert finished >= 3  # pvc (least violation), adaptive and opvc_robust reach s = 1 here
    text = format_bench({"experiment": ex})
    assert "cylinder_experiment" in text and all(f"  {label} " in text for label in STEP_BENCH_METHODS)


def test_topp_scaling_example_writes_plot_and_record(bench_cli, tmp_path):
    """examples/topp_scaling.py on the session's bench output: the record (command, commit, the
    bench's TOPP section) and the scaling figure."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    src = tmp_path / "bench.json"
    src.write_text(bench_cli["stdout"])
    script = Path(__file__).resolve().parents[1] / "examples" / "topp_scaling.py"
    out = subprocess.run([sys.executable, str(script), str(src), str(tmp_path / "docs")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rec = json.loads((tmp_path / "docs" / "results" / "topp_bench.json").read_text())
    assert rec["command"] == "opvc bench --json" and len(rec["commit"]) == 40
    assert rec["topp"] == json.loads(bench_cli["stdout"])["topp"]
    assert (tmp_path / "docs" / "topp_scaling.png").stat().st_size > 10000


def test_bench_step_keys(bench_cli):
    """opvc bench's step/sim sections: every method, every key, both engines on the same run
    (the session's `opvc bench --json -n 200`, conftest.bench_cli)."""
    import json

    from opvc_runtime.app.bench import PYTHON_RUN_METHODS, SHORT_PYTHON_RUN_METHODS, STEP_BENCH_METHODS

    out = json.loads(bench_cli["stdout"])
    assert {"pvc", "adaptive", "opvc"} <= set(PYTHON_RUN_METHODS) <= set(STEP_BENCH_METHODS)
    assert set(SHORT_PYTHON_RUN_METHODS) <= set(PYTHON_RUN_METHODS)  # -n 200 is the short bench
    for label in STEP_BENCH_METHODS:
        st, sim = out["step"][label], out["sim"][label]
        for k in ("c_median_us", "c_p99_us", "python_median_us"):
            assert st[k] > 0, (label, k)
        assert sim["realtime_factor"] > 0, label
        b = sim["per_step"]  # the cylinder's plant is ideal: the breakdown replays the run's rows
        assert b["replayed"] and b["dart_us"] > 0 and b["step_call_us"] > 0, (label, b)
        assert b["loop_us"] == pytest.approx(b["dart_us"] + b["step_call_us"] + b["loop_overhead_us"]), label
        if label in SHORT_PYTHON_RUN_METHODS:  # both engines on the same run (agreement: test_whole_runs_agree)
            assert sim["python_status"] == sim["status"] and sim["python_realtime_factor"] > 0, label
            assert (sim["python_T"] is None) == (sim["T"] is None), label
        else:  # the full bench's others, opvc_robust (test_robust_whole_run_cylinder compares its engines)
            assert sim["python_T"] is None and sim["python_realtime_factor"] is None, label
        assert sim["status"] in ("finished", "overran_end"), label
    # a re-planning step: the closed-loop step times without and with a re-plan, the whole run
    from opvc_runtime.app.bench import REPLAN_BENCH_METHODS, format_bench

    for label in REPLAN_BENCH_METHODS:
        st, sim = out["step"][label], out["sim"][label]
        for k in ("c_median_us", "c_p99_us", "c_max_us", "replan_median_us", "replan_p99_us", "replan_max_us"):
            assert st[k] > 0, (label, k)
        assert st["n_replan"] >= sim["replans"] > 0 and st["n"] + st["n_replan"] == st["states"], label  # asked, made
        assert sim["realtime_factor"] > 0 and sim["status"] == "finished" and sim["per_step"]["replayed"], label
    text = format_bench(out)
    assert all(label in text for label in (*STEP_BENCH_METHODS, *REPLAN_BENCH_METHODS))
    assert text.count("loop overhead") == len(STEP_BENCH_METHODS) + len(REPLAN_BENCH_METHODS)
