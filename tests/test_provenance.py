"""Every stored table names the command that made it and the commit it ran at."""

import subprocess
from pathlib import Path

from opvc_runtime import provenance, sweep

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
    md = sweep.format_summary_markdown([entry, {**entry, "label": "pvc"}])
    lines = md.splitlines()
    assert len(lines) == 4 and all(line.startswith("|") and line.endswith("|") for line in lines)
    assert lines[0].count("|") == lines[1].count("|") == lines[2].count("|")
    assert "| opvc | 2.0 [1.0, 3.0] | - | 0 [0, 2] | 2/3 | 0/3 | 1/3 | 1/3 | finished 2, diverged 1 |" in lines[2]
