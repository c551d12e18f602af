"""What a new user hits first (issue 7 item 6): each papercut's fix, with real runs.

Every error here is one line on stderr and exit status 2, raised before any expensive work.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap

import pytest

from opvc_codegen import path as path_mod
from opvc_codegen.errors import DegeneratePathError
from opvc_codegen.scenario import apply_overrides, load_scenario
from opvc_runtime.app.cli import main
from opvc_runtime.app.commands import Progress, print_rows, adaptive_min_k_gamma_row
from opvc_runtime.app.table import K_GAMMA_NONE, PAPER_TABLE_II, markdown_table

ZERO = ["--set", "path.x=0.5", "--set", "path.y=0", "--set", "path.z=0.3"]
# x stands still for s < 0.5: |p'(s)| = 0 on an interval
STILL = ["--set", "path.x=0.5 + 0.1*(s - 0.5 + abs(s - 0.5))", "--set", "path.y=0",
         "--set", "path.z=0.3"]


def _one_line_exit_2(capsys, argv, fragment):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert fragment in lines[0] and "Traceback" not in cap.err
    return cap


@pytest.mark.parametrize("extra, fragment", [(ZERO, "has zero length"),
                                             (STILL, "vanishes on s in [0.000, 0.499]")])
@pytest.mark.parametrize("command", [["reproduce", "cylinder", "--quiet"],
                                     ["simulate", "cylinder", "--method", "opvc"]])
def test_degenerate_paths_are_one_line_errors(capsys, tmp_path, command, extra, fragment):
    argv = command + (["--out", str(tmp_path / "o")] if command[0] == "reproduce" else []) + extra
    _one_line_exit_2(capsys, argv, fragment)
    assert not (tmp_path / "o" / "results.json").exists()


def test_degenerate_paths_in_python():
    with pytest.raises(DegeneratePathError, match="zero length"):
        path_mod.parametric("0.5", "0", "0.3")
    with pytest.raises(DegeneratePathError, match="vanishes"):
        path_mod.parametric("0.5 + 0.1*(s - 0.5 + abs(s - 0.5))", "0", "0.3")
    # an isolated zero of the speed (a cusp at one s) is a path, not an error
    path_mod.parametric("0.5 + 0.1*(s - 0.5)**2", "0", "0.3")


@pytest.mark.parametrize("argv, fragment", [
    (["reproduce", "cylinder", "--out", "/proc/opvc/out"], "--out '/proc/opvc/out' cannot be written"),
    (["simulate", "cylinder", "--method", "pvc", "--plot", "/proc/opvc/run.png"],
     "--plot '/proc/opvc/run.png': directory '/proc/opvc' cannot be written"),
    (["topp", "cylinder", "--plot", "/proc/opvc/fig1.png"],
     "--plot '/proc/opvc/fig1.png': directory '/proc/opvc' cannot be written"),
    (["tune", "cylinder", "--set", "opvc.N=1"], "[opvc] N must be >= 2"),
])
def test_unwritable_outputs_fail_before_any_work(capsys, argv, fragment):
    cap = _one_line_exit_2(capsys, argv, fragment)
    # nothing ran: no progress line, no table
    assert cap.out == "" and "offline" not in cap.err


def test_argparse_errors_are_one_line(capsys):
    _one_line_exit_2(capsys, ["simulate"], "the following arguments are required")
    _one_line_exit_2(capsys, ["reproduce", "cylinder", "--bogus"], "unrecognized arguments: --bogus")
    _one_line_exit_2(capsys, ["sim"], "invalid choice")


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "cylinder", "--method", "opvc", "--set", "opvc.w_hgh=1"],
     "unknown key 'w_hgh' in [opvc]; allowed: alpha, inversion_policy, k_gamma, w_high"),
    (["simulate", "cylinder", "--method", "opvc", "--set", "opvc.N=two"], "[opvc] N must be int"),
    (["reproduce", "cylinder", "--set", "critical"], "expected section.key=value"),
    (["tune", "cylinder", "--set", "pvc.alpha=-1"], "[pvc] alpha must be > 0"),
    (["simulate", "cylinder", "--method", "pvc", "--k-gamma", "3"],
     "unknown parameter(s) 'k_gamma' for method 'pvc'"),
])
def test_set_is_validated_like_the_toml(capsys, argv, fragment):
    _one_line_exit_2(capsys, argv, fragment)


@pytest.mark.dart
def test_set_reaches_the_run(capsys):
    assert main(["simulate", "cylinder", "--method", "opvc", "--json",
                 "--set", "opvc.w_high=2000", "--set", "pvc.alpha=90"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["params"]["w_high"] == 2000.0 and row["params"]["alpha"] == 90.0
    assert "w_h" not in row["params"]  # one spelling


def test_broken_dartpy_is_one_line_before_the_offline_pipeline(tmp_path):
    """A dartpy that does not import (here: a real module on the path that fails to load)."""
    (tmp_path / "dartpy.py").write_text("raise ImportError('libdart.so.6.13: cannot open shared object')\n")
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}
    code = "import sys; from opvc_runtime.app.cli import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.run([sys.executable, "-c", code, "reproduce", "cylinder", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "dartpy" in lines[0] and "libdart.so.6.13" in lines[0], p.stderr
    assert "offline" not in p.stderr  # checked first
    # the offline commands do not need dartpy and still work
    p = subprocess.run([sys.executable, "-c", code, "scenario", "show", "cylinder"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0 and "[path]" in p.stdout


UNFINISHED = {"label": "pvc", "method": "pvc", "status": "did_not_finish", "rmse_mm": 265.348,
              "emax_mm": 1457.5, "T": None, "dp_nom": None, "dp_true": None, "gamma_mean": 1.0,
              "gamma_f": 1.0, "bound_inversions": 607, "saturated_steps": 607, "end_speed": None,
              "settle_emax_mm": None, "sensor_faults": 0, "wall_time_s": 0.3, "T_true": 6.06,
              "params": {"alpha": 100.0, "inversion_policy": "saturate"}}
OVERRAN = {**UNFINISHED, "label": "pvc_least_violation", "status": "overran_end", "rmse_mm": 0.072,
           "emax_mm": 1.544, "T": 6.029, "dp_nom": 0.081, "dp_true": -0.004, "end_speed": 0.247,
           "settle_emax_mm": 469.5, "bound_inversions": 116}


def test_text_table_aligned_and_blanked(capsys):
    print_rows([UNFINISHED, OVERRAN])
    lines = capsys.readouterr().out.splitlines()
    head = lines[0][:lines[0].index("  flags")]
    for ln in lines[1:]:
        assert ln[len(head):len(head) + 2] == "  " and ln[len(head) - 1] != " ", (head, ln)
    assert "265.348" not in lines[1] and "1457" not in lines[1]  # did_not_finish: blanked
    assert "0.072" in lines[2] and "overran the end at ṡ = 0.247 1/s" in lines[2]
    assert "T < T_true" in lines[2]


def test_table_md_blanks_unfinished_runs():
    md = markdown_table([UNFINISHED, OVERRAN], "cylinder", PAPER_TABLE_II)
    pvc = next(ln for ln in md.splitlines() if ln.startswith("| PVC |"))
    assert "265" not in pvc and "1.46e+03" not in pvc and "1460" not in pvc
    assert "- (223)" in pvc  # the paper's value stays, beside a blank of ours
    lv = next(ln for ln in md.splitlines() if ln.startswith("| PVC (least violation)"))
    assert "overran_end" in lv and "T < T_true" in lv and "0.2470" in lv


@pytest.mark.dart
def test_k_gamma_search_without_inversion_free_candidate(capsys):
    from opvc_runtime.simulation.simulate import build_offline

    sc = load_scenario("cylinder")
    off = build_offline(sc)
    r = adaptive_min_k_gamma_row(off, sc, candidates=(0.0, 0.5))  # both invert (607, 579)
    row = r.metrics()
    assert row["k_gamma_search"] == K_GAMMA_NONE and row["params"]["k_gamma"] == 0.5
    assert [k for k, _, _ in row["k_gamma_tried"]] == [0.0, 0.5]
    assert all(n > 0 for _, n, _ in row["k_gamma_tried"])
    assert f"k_γ search: {K_GAMMA_NONE}" in markdown_table([row], "cylinder", PAPER_TABLE_II)
    print_rows([row])
    assert f"k_γ search: {K_GAMMA_NONE}" in capsys.readouterr().out
    ok = adaptive_min_k_gamma_row(off, sc, candidates=(5.0,)).metrics()
    assert ok["k_gamma_search"] == "inversion-free" and ok["bound_inversions"] == 0


def test_progress_is_tqdm_on_a_tty_and_lines_in_a_log(caplog, capsys):
    caplog.set_level(logging.INFO, logger="opvc")
    bar = Progress(total=2)  # stderr is captured, not a terminal: log lines
    assert not bar.tty and bar.bar.disable
    bar.update("offline", advance=True)
    bar.update("opvc: finished", advance=True)
    bar.close()
    assert [r.getMessage() for r in caplog.records] == ["[1/2] offline", "[2/2] opvc: finished"]
    assert "\r" not in capsys.readouterr().err
    quiet = Progress(total=1, enabled=False)
    quiet.update("x", advance=True)
    assert len(caplog.records) == 2
    # on a terminal the same calls drive a tqdm bar (checked through a pseudo-terminal)
    script = textwrap.dedent("""
        import fcntl, os, pty, struct, sys, termios
        pid, fd = pty.fork()
        if pid == 0:
            fcntl.ioctl(2, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 100 columns
            from opvc_runtime.app.commands import Progress
            b = Progress(total=3)
            for i in range(3):
                b.update(f"step {i}", advance=True)
            b.close()
            sys.stderr.flush()
            os._exit(0)
        out = b""
        while True:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
        os.waitpid(pid, 0)
        sys.stdout.buffer.write(out)
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert b"3/3" in p.stdout and b"step 2" in p.stdout and b"\r" in p.stdout, p.stdout


def _md_rows(text: str) -> list[list[str]]:
    """The cells of the first markdown table in ``text`` (header first, the rule left out)."""
    start = text.index("\n|") + 1
    lines = []
    for ln in text[start:].splitlines():
        if not ln.startswith("|"):
            break
        lines.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return [lines[0]] + lines[2:]


def test_readme_table_is_the_stored_reproduce_result():
    """The README's reproduce table is a column subset of docs/results/reproduce_cylinder.md, cell
    for cell (every number in it traceable to the stored result), and uses the run statuses."""
    from pathlib import Path

    from opvc_codegen.status import RunStatus

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    shown = _md_rows(readme[readme.index("## What it reproduces"):])
    stored = _md_rows((root / "docs" / "results" / "reproduce_cylinder.md").read_text())
    head, rows = stored[0], {r[0]: r for r in stored[1:]}
    cols = [head.index(c) for c in shown[0][1:]]
    assert len(shown) == len(stored) and shown[0][0] == "row"
    for r in shown[1:]:
        assert r[1:] == [rows[r[0]][i] for i in cols], r[0]
    statuses = {r[1] for r in shown[1:]} - {"-"}
    assert statuses and statuses <= {str(x) for x in RunStatus}, statuses
