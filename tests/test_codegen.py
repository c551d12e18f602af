"""Code generation: committed generated/ up to date, reproducible, tamper detection; C example; build
errors (missing compiler, stale manifest); benchmark smoke test."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from opvc_codegen import artifacts, codegen
from opvc_codegen.errors import CodegenError
from opvc_runtime import OpvcSolver
from opvc_runtime import ReferenceOpvcSolver
from opvc_runtime.backend import build as rbuild

# one worker: every artifact's text (check, generate, the manifest's hashes) is made once per
# process, the fresh-process regeneration (conftest.regenerated) once per session
pytestmark = [pytest.mark.codegen, pytest.mark.xdist_group("codegen")]

GEN = codegen.default_out_dir()


def _copy_generated(dst: Path) -> Path:
    """A copy of the committed generated/ (the files its manifest lists, which test_regeneration_
    is_byte_identical shows are the ones codegen writes)."""
    dst.mkdir(parents=True, exist_ok=True)
    listed = {fn for art in codegen.read_manifest()["artifacts"].values() for fn in art["files"]}
    for fn in sorted(listed | {codegen.MANIFEST}):
        shutil.copy2(GEN / fn, dst / fn)
    return dst


def test_committed_generated_is_up_to_date():
    assert codegen.check() == []
    assert codegen.check(GEN, deep=False) == []


@pytest.mark.slow
def test_regeneration_is_byte_identical(tmp_path, regenerated):
    # a fresh process (the session's one regeneration, `regenerated`) produces the committed bytes
    # (no hidden state, timestamps, dict order, ...), every file codegen writes and no other
    fresh = sorted(str(p.relative_to(regenerated)) for p in regenerated.rglob("*") if p.is_file())
    assert fresh == sorted(codegen.expected_files())
    for fn in fresh:
        assert (regenerated / fn).read_bytes() == (GEN / fn).read_bytes(), fn
    written = codegen.generate(tmp_path)
    assert sorted(written) == fresh
    for fn in written:
        assert (tmp_path / fn).read_bytes() == (GEN / fn).read_bytes(), fn
    assert codegen.generate(tmp_path) == []  # second run: nothing to write


def test_manifest_content():
    m = codegen.read_manifest()
    assert m["regenerate"] == "opvc codegen"
    for name, art in codegen.ARTIFACTS.items():
        entry = m["artifacts"][name]
        assert entry["formulation_hash"] == art.hash()
        for fn, digest in entry["files"].items():
            assert codegen.sha256_text((GEN / fn).read_text()) == digest
    assert {"opvc_qp_N5", "opvc_topp_K1000", "opvc_step_panda_ct", "opvc_step_panda_exp"} <= set(m["artifacts"])


def test_tampered_and_missing_files_are_reported(tmp_path, capsys):
    d = _copy_generated(tmp_path / "g")
    assert codegen.check(d) == []
    c = d / "opvc_qp_N5.c"
    c.write_text(c.read_text().replace("casadi_fmax", "casadi_fmaX", 1))
    (d / "opvc_step_panda_exp.h").unlink()
    problems = codegen.check(d)
    assert any(p.startswith("opvc_qp_N5.c: stale") for p in problems), problems
    assert any(p.startswith("opvc_step_panda_exp.h: missing") for p in problems), problems
    shallow = codegen.check(d, deep=False)
    assert any(p.startswith("opvc_qp_N5.c: modified") for p in shallow), shallow
    assert any(p.startswith("opvc_step_panda_exp.h: missing") for p in shallow), shallow
    assert codegen.main_codegen(check=True, out_dir=d) == 1
    err = capsys.readouterr().err
    assert "opvc_qp_N5.c" in err and "opvc codegen" in err
    assert codegen.main_codegen(check=False, out_dir=d) == 0
    assert codegen.check(d) == []
    assert codegen.main_codegen(check=True, out_dir=d) == 0


def test_stale_manifest_formulation_hash(tmp_path):
    d = _copy_generated(tmp_path / "g")
    m = json.loads((d / "manifest.json").read_text())
    m["artifacts"]["opvc_qp_N5"]["formulation_hash"] = "0" * 64
    (d / "manifest.json").write_text(json.dumps(m))
    assert any(p.startswith("manifest.json: stale") for p in codegen.check(d))
    # the loader compares the library's exported hash with the manifest (no symbolic rebuild)
    with pytest.raises(CodegenError, match=r"formulation .* generated/ is stale: run `opvc codegen`"):
        artifacts.load("opvc_qp_N5", source_dir=d)


def test_tampered_source_refused_by_build(tmp_path):
    d = _copy_generated(tmp_path / "g")
    c = d / "opvc_qp_N5.c"
    c.write_text(c.read_text() + "\n/* edited */\n")
    with pytest.raises(CodegenError, match=r"generated/ is stale: run `opvc codegen` \(opvc_qp_N5.c"):
        rbuild.build_qp_library(5, source_dir=d)
    (d / "manifest.json").unlink()
    with pytest.raises(CodegenError, match=r"manifest.json is missing.*opvc codegen"):
        rbuild.build_qp_library(5, source_dir=d)


def test_build_from_copied_sources(tmp_path):
    """Sources copied elsewhere build the very library of the committed ones (the cache key is the
    bytes, flags and compiler, not the folder), in the session's cache: no compile when it is warm
    (compile-then-cached on a fresh cache: tests/test_cli_codegen.py, `opvc build`)."""
    d = _copy_generated(tmp_path / "g")
    lib = rbuild.build_qp_library(5, source_dir=d)
    assert lib.is_file() and lib == rbuild.build_qp_library(5)
    s = OpvcSolver(5, library=lib)
    a = np.ones((5, 7))
    assert s.solve(a, np.zeros((5, 7)), np.zeros(5), 0.5, -np.ones(7), np.ones(7)) == (1.0, "optimal")


def test_missing_compiler_message(tmp_path, monkeypatch):
    """No compiler on a cold cache: loading the QP is one CodegenError naming the fix."""
    empty = tmp_path / "empty_bin"
    empty.mkdir()
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path / "fresh_cache"))
    with pytest.raises(CodegenError) as exc:
        OpvcSolver(5)
    assert str(exc.value) == "no C compiler found (looked for $CC, cc, gcc): install one, e.g. apt-get install gcc"


@pytest.mark.slow
def test_concurrent_builds_are_atomic(two_processes_another_casadi):
    """Two processes started together want the same library on a fresh cache (the committed
    QP, n = 7): one compiles, the other waits on the folder's lock and reuses it; both solve; one
    library, no leftovers. The two are conftest.two_processes_another_casadi (they also pretend
    another casadi is installed, which a self-contained QP's build ignores: test_casadi_version.py)."""
    runs = two_processes_another_casadi
    assert runs["returncodes"] == [0, 0], runs["stderr"]
    for out in runs["outputs"]:
        assert out["qp"] == [1.0, "optimal"]
    assert len(runs["libraries"]) == 1, runs["libraries"]
    assert runs["leftovers"] == []


def _example_instance(c_shift):
    N, NJ = 5, 7
    lim = np.array([54.0, 54, 54, 54, 12, 12, 12])
    k = np.arange(N)[:, None]
    j = np.arange(NJ)[None, :]
    a = 10.0 * np.sin(1.0 + k + 2.0 * j)
    c = 0.5 * lim * np.cos(0.3 * k + j) + c_shift
    w = np.where(np.arange(N) < 2, 1500.0, 50.0)
    return a, c, w, 0.9, -lim, lim


def test_c_example_compiles_and_runs(tmp_path):
    cc = rbuild.find_compiler()
    exe = tmp_path / "opvc_qp_example"
    cmd = [cc, "-O2", "-std=c99", "-Wall", "-Werror=implicit-function-declaration", "-I", str(GEN),
           str(GEN / "example" / "opvc_qp_example.c"), str(GEN / "opvc_qp_N5.c"), "-lm", "-o", str(exe)]
    subprocess.run(cmd, check=True, capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.splitlines()
    parsed = {}
    assert out[-1] == "formulation " + codegen.read_manifest()["artifacts"]["opvc_qp_N5"]["formulation_hash"]
    for line in out[:-1]:
        case, xs, sts, name = line.split()
        parsed[case] = (float(xs.split("=")[1]), int(sts.split("=")[1]), name)
    assert set(parsed) == {"feasible", "infeasible", "invalid", "raw"}
    gen, ref = OpvcSolver(5), ReferenceOpvcSolver(5)
    names = {0: "optimal", 1: "infeasible", 2: "invalid_input"}
    p_feas, p_inf = _example_instance(0.0), _example_instance(20.0)
    p_nan = list(_example_instance(0.0))
    p_nan[1] = p_nan[1].copy()
    p_nan[1][2, 3] = np.nan
    for case, p in (("feasible", p_feas), ("infeasible", p_inf), ("invalid", p_nan), ("raw", p_feas)):
        x, st, name = parsed[case]
        assert names[st] == name
        xg, sg = gen.solve(*p)
        xr, sr = ref.solve(*p)
        assert sg == sr == name, case
        assert abs(x - xg) <= 1e-12 and abs(x - xr) <= 1e-9, (case, x, xg, xr)
    assert parsed["feasible"][1] == 0 and parsed["infeasible"][1] == 1 and parsed["invalid"][1] == 2


def test_header_compiles_as_cxx_if_available(tmp_path):
    cxx = shutil.which("c++") or shutil.which("g++")
    if cxx is None:
        pytest.skip("no C++ compiler")
    src = tmp_path / "t.cpp"
    src.write_text('#include "opvc_qp_N5.h"\n'
                   "int main() { double x; return opvc_qp_N5_N == 5 ? 0 : 1; }\n")
    subprocess.run([cxx, "-fsyntax-only", "-I", str(GEN), str(src)], check=True, capture_output=True)


def test_generated_has_no_malloc_or_mutable_static():
    for name in (n for n in codegen.ARTIFACTS if n.startswith("opvc_qp")):  # the committed QPs
        text = (GEN / f"{name}.c").read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text)
        for line in text.splitlines():
            s = line.strip()
            if s.startswith("static ") and "(" not in s.split("=")[0]:
                assert s.startswith("static const"), s


def test_work_sizes_match_readme_claims():
    """README promises about 5 KB (N = 5) / 9 KB (N = 10) of stack for the convenience entry point, no iw."""
    for N, limit in ((5, 5e3), (10, 9e3)):
        h = ((codegen.locate_qp(N)[1] or GEN) / f"opvc_qp_N{N}.h").read_text()  # N = 10: on first use
        sz = {k: int(re.search(rf"#define opvc_qp_N{N}_SZ_{k} (\d+)", h).group(1)) for k in ("ARG", "RES", "IW", "W")}
        assert sz["IW"] == 0
        assert 8 * (sz["W"] + sz["ARG"] + sz["RES"]) <= limit, sz


def test_cache_key_is_sources_flags_and_compiler():
    files = {"a.c": b"int f(void) { return 1; }\n"}
    key = artifacts.cache_key(files, list(artifacts.CFLAGS), "/usr/bin/cc\0gcc 12.2")
    assert key == artifacts.cache_key(dict(files), list(artifacts.CFLAGS), "/usr/bin/cc\0gcc 12.2")
    assert key != artifacts.cache_key({"a.c": b"int f(void) { return 2; }\n"}, list(artifacts.CFLAGS),
                                      "/usr/bin/cc\0gcc 12.2")
    assert key != artifacts.cache_key(files, [*artifacts.CFLAGS, "-lm"], "/usr/bin/cc\0gcc 12.2")
    assert key != artifacts.cache_key(files, list(artifacts.CFLAGS), "/usr/bin/cc\0gcc 13.1")
    assert key != artifacts.cache_key(files, list(artifacts.CFLAGS), "/usr/bin/clang\0gcc 12.2")


def test_every_library_exports_its_formulation_hash():
    m = codegen.read_manifest()
    for name, entry in m["artifacts"].items():
        assert f"{name}_formulation_hash" in entry["exports"]
        assert entry["links"] in artifacts.LINKS and entry["c_file"] in entry["files"]
    loaded = artifacts.load("opvc_qp_N5")
    fh = loaded.lib.opvc_qp_N5_formulation_hash
    fh.restype = __import__("ctypes").c_char_p
    assert fh().decode() == m["artifacts"]["opvc_qp_N5"]["formulation_hash"]
    # the QP is self-contained C: no casadi version recorded, only libm linked
    assert "casadi" not in m["artifacts"]["opvc_qp_N5"]
    assert artifacts.describe("opvc_qp_N5").flags() == ([], ["-lm"])
    # the TOPP links casadi's fatrop: the exact casadi version is recorded
    assert m["artifacts"]["opvc_topp_K1000"]["casadi"] == m["casadi"]


def test_wrapper_templates_are_files():
    for t in ("qp_wrapper.c", "qp_wrapper.h", "topp_wrapper.c", "topp.h"):
        assert (artifacts.TEMPLATE_DIR / t).is_file()
    assert "@NAME@_formulation_hash" in artifacts.template("qp_wrapper.c")


def test_register_artifact_is_generic(tmp_path):
    art = codegen.Artifact("dummy_test", c_file="dummy.txt", exports=(),
                           produce=lambda: {"dummy.txt": "hello\n"},
                           formulation=lambda: codegen.sha256_text("dummy"))
    codegen.register_artifact(art)
    try:
        with pytest.raises(ValueError):
            codegen.register_artifact(art)
        codegen.generate(tmp_path)
        assert (tmp_path / "dummy.txt").read_text() == "hello\n"
        assert "dummy_test" in codegen.read_manifest(tmp_path)["artifacts"]
        assert codegen.check(tmp_path) == []
    finally:
        del codegen.ARTIFACTS["dummy_test"]


def test_build_sources_is_the_one_compile_and_names_a_compile_error(tmp_path, monkeypatch):
    """artifacts.build_sources (what build() calls): a C error is one
    CodegenError naming the file and the compiler's message; nothing is left in the cache."""
    from opvc_codegen import artifacts

    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.raises(CodegenError, match=r"(?s)compiling broken\.c failed .*error"):
        artifacts.build_sources("broken", {"broken.c": b"int broken(void) { return ; }\nint x = ;\n"}, "broken.c")
    assert not list((tmp_path / "cache").rglob("*.so")) and not list((tmp_path / "cache").rglob(".build-*"))
    with pytest.raises(ValueError, match="links must be one of"):
        artifacts.build_sources("x", {"x.c": b""}, "x.c", links="static")


def test_extra_cflags_from_the_environment_build_their_own_library(tmp_path, monkeypatch):
    """``$OPVC_CFLAGS`` (what .ci/portability sets) is appended to the compile and to the cache
    key: the same sources under other flags are another library; a non-flag is one CodegenError."""
    from opvc_codegen import artifacts

    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path / "cache"))
    files = {"two.c": b"int two(void) { return 2; }\n"}
    monkeypatch.delenv("OPVC_CFLAGS", raising=False)
    plain, _ = artifacts.build_sources("two", files, "two.c")
    monkeypatch.setenv("OPVC_CFLAGS", "-O3 -ffp-contract=fast")
    tuned, seconds = artifacts.build_sources("two", files, "two.c")
    assert tuned != plain and tuned.is_file() and seconds > 0
    monkeypatch.setenv("OPVC_CFLAGS", "O3")
    with pytest.raises(CodegenError, match=r"OPVC_CFLAGS holds 'O3', not a compiler flag"):
        artifacts.build_sources("two", files, "two.c")
