"""No row aborts a job (issue 16 item 4): a run that diverges in the settle window after a normal
path is a ``diverged`` row with its message, on both engines, in ``opvc reproduce`` (every row
written) and in a sweep cell (the other cell runs). tests/data/settle_diverge.toml: a 1 cm line on
a plant 0.128x the model without torque clipping, whose slightly unstable loop (spectral radius
1.026) becomes non-finite 0.15 s into the hold at p(1); the stability check names it, so the
commands run it only with ``--allow-unstable``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from opvc_codegen.errors import SimulationError
from opvc_runtime.app.cli import main
from opvc_runtime.app.commands import ROWS, reproduce, row_method
from opvc_runtime.simulation.simulate import build_offline, simulate

pytestmark = [pytest.mark.dart]

SCENARIO = str(Path(__file__).parent / "data" / "settle_diverge.toml")


@pytest.fixture(scope="module")
def offline():
    return build_offline(SCENARIO)


@pytest.mark.parametrize("engine", ["c", "python"])
def test_settle_window_divergence_is_a_diverged_run(offline, engine):
    method, params = row_method(offline.scenario, "pvc_least_violation")
    r = simulate(offline, method, params, engine=engine)
    assert r.extra["engine"] == engine
    assert r.status == "diverged" and "diverged in the settle window after the end" in r.message
    assert "the path itself: reached s = 1" in r.message
    # the path itself was normal: it reached s = 1 at the nominal time, its samples finite
    assert r.T == pytest.approx(offline.T_nominal, rel=1e-3)
    assert np.isfinite(r.tip_error).all() and r.emax_mm < 1.0
    assert r.metrics()["status"] == "diverged"
    with pytest.raises(SimulationError, match="settle window"):
        simulate(offline, method, params, engine=engine, raise_on_divergence=True)


def test_both_engines_diverge_at_the_same_time(offline):
    method, params = row_method(offline.scenario, "opvc")
    t = [float(simulate(offline, method, params, engine=e).message.split("t = ")[1].split(" s")[0])
         for e in ("c", "python")]
    assert t[0] == pytest.approx(t[1], abs=1.5e-3)  # one step


def test_reproduce_writes_every_row_when_runs_diverge(tmp_path, capsys):
    """Without --allow-unstable: the check's one line, exit 2, before any run; with it: every row
    (the k_γ search included) is ``diverged`` in the settle window, and results.json / table.md
    hold all of them."""
    assert main(["reproduce", SCENARIO, "--quiet", "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unstable" in err and "joint" in err
    res = reproduce(SCENARIO, tmp_path / "yes", progress=False, figures=False, allow_unstable=True)
    rows = json.loads((tmp_path / "yes" / "results.json").read_text())
    assert [r["label"] for r in rows] == list(ROWS)
    assert all(r["status"] == "diverged" and "settle window" in r["message"] for r in rows), rows
    assert len(res["rows"]) == len(ROWS)
    from opvc_runtime.app.table import row_flags

    assert all("T < T_true" not in row_flags(r) for r in rows)  # a diverged row's T is not a time
    table = (tmp_path / "yes" / "table.md").read_text()
    assert table.count("diverged") >= len(ROWS)
    tried = rows[ROWS.index("adaptive_min_k_gamma")]["k_gamma_tried"]
    assert len(tried) > 1 and all(status == "diverged" for _, _, status in tried)


@pytest.mark.slow
def test_a_diverging_sweep_cell_is_diverged_rows_and_the_other_cell_runs(tmp_path):
    from opvc_runtime.app.sweep import sweep

    res = sweep(SCENARIO, [("true_model.mass_scale", [1.1, 0.128])], 2,
                ["pvc_least_violation", "opvc"], tmp_path, workers=1, progress=False,
                figures=False, allow_unstable=True)
    runs = res["runs"]
    assert len(runs) == 8
    for r in runs:
        if r["true_model.mass_scale"] == 0.128:
            assert r["status"] == "diverged" and "settle window" in r["message"], r
        else:
            assert r["status"] in ("finished", "overran_end"), r
    assert "diverged 2" in (tmp_path / "summary.txt").read_text()
