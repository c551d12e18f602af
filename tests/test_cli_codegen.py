"""`opvc codegen` regenerates (a no-op on the committed tree) and rebuilds the libraries."""

import pytest

from opvc_runtime.cli import main

pytestmark = pytest.mark.codegen


@pytest.mark.xdist_group("codegen")  # beside tests/test_codegen.py: one regeneration per worker
def test_codegen_rebuilds_libraries_into_the_cache(capsys):
    """Into the session's build cache (the one every other test loads from): the TOPP library is
    compiled cold once per cache, not once more here; each library lands where load() finds it."""
    from pathlib import Path

    from opvc_codegen import artifacts

    assert main(["codegen", "--check"]) == 0
    assert "up to date" in capsys.readouterr().out
    assert main(["codegen"]) == 0
    out = capsys.readouterr().out
    assert "already up to date" in out            # regeneration changes nothing
    built = [ln for ln in out.splitlines() if ln.startswith("built ")]
    assert len(built) == 4
    for name in ("libopvc_qp_N5.so", "libopvc_qp_N10.so", "libopvc_topp_K1000.so", "libopvc_step_panda_ct.so"):
        lib = Path(next(ln for ln in built if name in ln).split()[1])
        assert lib.is_file() and lib.parent.parent == artifacts.cache_root()
        assert artifacts.build(name[3:-3])[0] == lib  # the one cache key of that artifact


@pytest.mark.slow
@pytest.mark.dart
@pytest.mark.xdist_group("bench")
def test_bench_json_has_the_issue_keys(bench_cli):
    import json

    assert bench_cli["rc"] == 0  # `opvc bench --json -n 2000`, once per session (conftest.bench_cli)
    out = json.loads(bench_cli["stdout"])
    for k in ("c_median_us", "c_p99_us", "python_call_median_us", "reference_median_us",
              "reference_over_c_median"):
        assert out["qp"][k] > 0, k
    for k in ("generated_s", "reference_s", "toppra_s"):
        assert out["topp"][k] > 0, k
    T = [out["topp"][k] for k in ("T_generated", "T_reference", "T_toppra")]
    assert abs(T[0] - T[1]) <= 1e-6 * T[1]          # generated vs in-process
    assert abs(T[0] - T[2]) <= 1e-3 * T[2]          # both within 0.1 % of toppra
