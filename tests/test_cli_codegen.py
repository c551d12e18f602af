"""`opvc codegen` regenerates (a no-op on the committed tree) and rebuilds the libraries."""

from opvc_runtime.cli import main


def test_codegen_rebuilds_libraries_into_the_cache(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path))
    assert main(["codegen", "--check"]) == 0
    assert "up to date" in capsys.readouterr().out
    assert main(["codegen"]) == 0
    out = capsys.readouterr().out
    assert "already up to date" in out            # regeneration changes nothing
    built = [ln for ln in out.splitlines() if ln.startswith("built ")]
    assert len(built) == 3
    for name in ("libopvc_qp_N5.so", "libopvc_qp_N10.so", "libopvc_topp_K1000.so"):
        assert any(name in ln for ln in built)
        assert len(list(tmp_path.glob(f"*/{name}"))) == 1
