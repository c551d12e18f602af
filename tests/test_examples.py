"""The runnable examples in examples/ run and print what they promise."""

from __future__ import annotations

import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.dart, pytest.mark.codegen]

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(name: str, *args: str) -> str:
    """``python examples/NAME ARGS`` in a fresh process: its stdout."""
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def run_here(capsys, monkeypatch, name: str, *args: str) -> str:
    """The example run as ``__main__`` in this process (the script's own code, its argv), so it
    reuses the session's offline results (pipeline.cached_offline): its stdout. One example
    (qp_solver.py) still runs in a fresh process, as a user starts it."""
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / name), *args])
    capsys.readouterr()
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    return capsys.readouterr().out


def test_qp_solver_example_generated_equals_reference():
    lines = run("qp_solver.py").splitlines()
    assert len(lines) == 4
    vals = [re.search(r"x = γ² = ([0-9.]+)\s+status = (\w+)", ln).groups() for ln in lines]
    assert vals[0] == vals[1] and vals[0][1] == "optimal"
    assert vals[2] == vals[3] and vals[2][1] == "infeasible"


def test_user_path_example_runs_opvc_without_inversion(capsys, monkeypatch):
    out = run_here(capsys, monkeypatch, "user_path_opvc.py")
    # the paper's 4 % horizon runs away on the vertical circle; the robust OPVC finishes
    assert re.search(r"OPVC robust: finished, .* bound inversions = 0\n", out), out
    T = float(re.search(r"T_nominal = ([0-9.]+)", out).group(1))
    assert 1.0 < T < 3.0


@pytest.mark.parametrize("scenario", ["vertical_circle.toml"])
def test_example_scenario_works_with_the_cli(capsys, scenario):
    from opvc_runtime.app.cli import main

    assert main(["topp", str(EXAMPLES / scenario)]) == 0
    assert "critical regions" in capsys.readouterr().out


def test_simulate_api_example(capsys, monkeypatch, cylinder_offline):
    out = run_here(capsys, monkeypatch, "simulate_api.py")
    # both reach s = 1; the honest end reports that they arrive still moving (overran_end)
    assert re.search(r"OPVC \(Table II\)\s+(finished|overran_end)", out)
    assert re.search(r"adaptive \(k_γ = 5\)\s+(finished|overran_end)", out)
