"""`opvc bench`'s QP and TOPP sections (the session's one bench run, conftest.bench_cli).

Here rather than in tests/test_codegen.py and tests/test_topp_codegen.py: pytest-xdist joins every xdist_group marker of a test,
so inside those modules (groups codegen, topp_codegen) these tests would form a group of its own and could wait on
the other worker for the bench run.
"""

import numpy as np
import pytest

pytestmark = [pytest.mark.codegen, pytest.mark.dart, pytest.mark.slow]


@pytest.mark.xdist_group("bench")
def test_bench_smoke(bench_cli):
    """The QP section of the session's `opvc bench --json -n 200` (conftest.bench_cli)."""
    import json

    from opvc_runtime.bench import format_bench

    r = json.loads(bench_cli["stdout"])["qp"]
    text = format_bench({"qp": r})
    assert "generated C" in text and "reference / C" in text
    for k in ("c_median_us", "c_p99_us", "python_call_median_us", "python_call_p99_us", "reference_median_us",
              "reference_p99_us", "reference_over_c_median", "python_over_c_median"):
        assert r[k] > 0, k


@pytest.mark.xdist_group("bench")
def test_bench_topp_keys(bench_cli):
    """The TOPP section of the session's `opvc bench --json -n 200` (conftest.bench_cli)."""
    import json

    out = json.loads(bench_cli["stdout"])["topp"]
    assert out["K"] == 1000  # the committed TOPP library's grid (tests/test_topp_codegen.py K)
    for key in ("generated_s", "reference_s", "toppra_s", "T_generated", "T_reference", "T_toppra"):
        assert key in out and np.isfinite(out[key])
    assert out["T_generated"] == pytest.approx(out["T_reference"], rel=1e-6)
    assert out["T_generated"] == pytest.approx(out["T_toppra"], rel=1e-3)
