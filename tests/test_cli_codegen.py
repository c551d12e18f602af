"""`opvc codegen` regenerates (a no-op on the committed tree) and rebuilds the libraries."""

import pytest

from opvc_runtime.app.cli import main

pytestmark = pytest.mark.codegen


@pytest.mark.xdist_group("codegen")  # beside tests/test_codegen.py: every artifact's text, made once per process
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
    assert len(built) == 3
    for name in ("libopvc_qp_N5.so", "libopvc_topp_K1000.so", "libopvc_step_panda_ct.so"):
        lib = Path(next(ln for ln in built if name in ln).split()[1])
        assert lib.is_file() and lib.parent.parent == artifacts.cache_root()
        assert artifacts.build(name[3:-3])[0] == lib  # the one cache key of that artifact


@pytest.mark.slow
@pytest.mark.dart
def test_bench_json_has_the_issue_keys(bench_cli):
    import json

    assert bench_cli["rc"] == 0  # `opvc bench --json -n 200`, once per session (conftest.bench_cli)
    out = json.loads(bench_cli["stdout"])
    for k in ("c_median_us", "c_p99_us", "python_call_median_us", "reference_median_us",
              "reference_over_c_median"):
        assert out["qp"][k] > 0, k
    for k in ("generated_s", "reference_s", "toppra_s"):
        assert out["topp"][k] > 0, k
    T = [out["topp"][k] for k in ("T_generated", "T_reference", "T_toppra")]
    assert abs(T[0] - T[1]) <= 1e-6 * T[1]          # generated vs in-process
    assert abs(T[0] - T[2]) <= 1e-3 * T[2]          # both within 0.1 % of toppra


def test_build_compiles_into_a_fresh_cache_then_reports_cached(tmp_path, monkeypatch, capsys):
    """`opvc build` compiles the libraries it is asked for (here the committed QP and one
    generated on first use, its sources generated first) into the build cache, one line each,
    then a total; the second call finds both cached."""
    from opvc_codegen import artifacts, codegen

    cache = tmp_path / "cache"
    monkeypatch.setenv("OPVC_CACHE_DIR", str(cache))
    only = "opvc_qp_N5,opvc_qp_rows_n6_*"
    assert main(["build", "--only", only]) == 0
    out = capsys.readouterr().out.splitlines()
    lines = {ln.split()[0]: ln.split()[1:] for ln in out[:-1]}
    assert set(lines) == {"opvc_qp_N5", "opvc_qp_rows_n6_N5"}
    assert all(rest[1] == "s" and float(rest[0]) > 0 for rest in lines.values()), out
    assert out[-1].startswith(f"2 libraries in {cache}: 2 compiled, 0 cached;"), out[-1]
    for lib in (artifacts.build("opvc_qp_N5")[0],
                artifacts.build("opvc_qp_rows_n6_N5", codegen.locate_qp(5, True, 6)[1])[0]):
        assert lib.is_file() and lib.parent.parent == cache  # where load() finds it: no compile
    assert main(["build", "--only", only]) == 0
    out = capsys.readouterr().out.splitlines()
    assert sorted(out[:-1]) == sorted(f"{n:<26} cached" for n in ("opvc_qp_N5", "opvc_qp_rows_n6_N5"))
    assert out[-1].startswith(f"2 libraries in {cache}: 0 compiled, 2 cached;")


def test_build_lists_every_builtin_library():
    from opvc_codegen import artifacts, codegen
    from opvc_runtime.backend.build import builtin_libraries, committed_libraries

    names = committed_libraries()
    assert names == sorted(artifacts.read_manifest()["artifacts"])
    assert builtin_libraries() == sorted({*names, *codegen.ON_DEMAND})
    assert builtin_libraries("opvc_step_robust_*") == [f"opvc_step_robust_{r}" for r in ("panda", "ur5", "xarm7")]


@pytest.mark.parametrize("case", ["unwritable_cache", "no_compiler", "no_match"])
def test_build_errors_are_one_line_before_any_compile(case, tmp_path, monkeypatch, capsys):
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path / "cache"))
    argv, want = ["build"], ""
    if case == "unwritable_cache":  # a cache folder below a regular file: cannot be created
        monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path / "file" / "cache"))
        want = "cannot be written"
    elif case == "no_compiler":
        monkeypatch.setenv("PATH", str(tmp_path / "empty"))
        monkeypatch.delenv("CC", raising=False)
        want = "no C compiler found"
    else:
        argv += ["--only", "opvc_qp_*,no_such_lib"]
        want = "--only 'no_such_lib' matches no library"
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("opvc build: error: ") and want in err, err
    assert not list(tmp_path.rglob("*.so"))
