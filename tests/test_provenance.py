"""Every stored table names the command that made it and the commit it ran at."""

import subprocess
import sys
from pathlib import Path

from opvc_runtime.app import provenance
from opvc_runtime.app import sweep_report

REPO = Path(__file__).resolve().parent.parent


def test_header_names_the_command_and_this_checkouts_commit():
    head = provenance.header(["/usr/local/bin/opvc", "reproduce", "cylinder", "--out", "out dir"])
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short=12", "HEAD"],
                         capture_output=True, text=True).stdout.strip()
    assert head.startswith("_Produced by `opvc reproduce cylinder --out 'out dir'` at commit ")
    if sha:  # a git checkout (an sdist has none: "unknown")
        assert f"at commit {sha}" in head
    assert provenance.command_line(["examples/calibrations.py", "--quick"]) == "python examples/calibrations.py --quick"
    assert provenance.command_line(["/usr/bin/python3", "examples/calibrations.py"]) == "python examples/calibrations.py"


def test_sweep_summary_markdown_is_a_table_of_every_cell_and_method():
    spread = {"median": 0.02, "min": 0.01, "max": 0.03, "n": 3}
    entry = {"cell": {"sensors.dq_noise_std": 0.001}, "label": "opvc", "runs": 3, "dp_true": spread,
             "emax_mm": None, "bound_inversions": {"median": 0, "min": 0, "max": 2, "n": 3},
             "finished": 2, "overran_end": 0, "failed": 1, "inverted": 1,
             "statuses": {"finished": 2, "diverged": 1}}
    md = sweep_report.format_summary_markdown([entry, {**entry, "label": "pvc"}])
    lines = md.splitlines()
    assert len(lines) == 4 and all(line.startswith("|") and line.endswith("|") for line in lines)
    assert lines[0].count("|") == lines[1].count("|") == lines[2].count("|")
    assert "| opvc | 2.0 [1.0, 3.0] | - | 0 [0, 2] | 2/3 | 0/3 | 1/3 | 1/3 | finished 2, diverged 1 |" in lines[2]


def test_the_stored_results_do_not_make_the_checkout_dirty(tmp_path):
    """Regenerating one result (a tracked file under docs/results/) leaves the next result's
    commit clean; any other tracked change is ``+dirty`` (in a clone of this checkout)."""
    if subprocess.run(["git", "-C", str(REPO), "rev-parse"], capture_output=True).returncode:
        return  # not a git checkout (an sdist)
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", "--local", str(REPO), str(clone)], check=True)
    load = ("import importlib.util, sys; spec = importlib.util.spec_from_file_location('p', sys.argv[1]); "
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); print(m.commit())")

    def commit_of():
        return subprocess.run([sys.executable, "-c", load, str(clone / "runtime" / "app" / "provenance.py")],
                              capture_output=True, text=True, check=True).stdout.strip()

    assert not commit_of().endswith("+dirty")
    (clone / "docs" / "results" / "README.md").write_text("regenerated\n")
    assert not commit_of().endswith("+dirty")
    (clone / "README.md").write_text("edited\n")
    assert commit_of().endswith("+dirty")
