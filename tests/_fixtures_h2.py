"""Shared fixtures of the code-generation tests (tests/test_codegen.py, tests/test_cli_codegen.py).

Regenerating every artifact's text (``codegen.expected_files``: the QPs, the TOPP, fifteen step
libraries) costs about 5 s of CPU. The tests need it once in a fresh process (no hidden state,
timestamps, dict order, ...) and otherwise read the texts of this process's artifacts (``check``,
``generate``, the manifest). :func:`regenerated` runs the one fresh-process regeneration per test
session and lets this process's artifacts take their texts from it, so nothing is generated twice.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def adopt_regeneration(folder: Path) -> int:
    """Give every registered artifact that has not produced its files yet the texts and formulation
    hash another process's ``codegen.generate(folder)`` wrote (exact bytes, decoded as written);
    the number of artifacts adopted. Artifacts absent from that manifest keep generating their own."""
    from opvc_codegen import codegen

    entries = json.loads((folder / codegen.MANIFEST).read_bytes())["artifacts"]
    adopted = 0
    for name, art in codegen.load_artifacts().items():
        entry = entries.get(name)
        if entry is None or art._files is not None:
            continue
        art._files = {fn: (folder / fn).read_bytes().decode("utf-8") for fn in entry["files"]}
        if art.formulation_hash is None:
            art.formulation_hash = entry["formulation_hash"]
        adopted += 1
    return adopted


@pytest.fixture(scope="session")
def regenerated(shared, tmp_path_factory):
    """The folder into which a fresh Python process wrote every artifact and the manifest
    (``codegen.generate``), once per session across xdist workers (``shared``); this process's
    artifacts adopt its texts (:func:`adopt_regeneration`). test_regeneration_is_byte_identical
    compares it with the committed generated/ byte for byte."""

    def make():
        out = tmp_path_factory.mktemp("fresh_regeneration")
        subprocess.run([sys.executable, "-c", f"from opvc_codegen.codegen import generate; generate({str(out)!r})"],
                       check=True, timeout=600)
        return str(out)

    folder = Path(shared("fresh_regeneration", make))
    adopt_regeneration(folder)
    return folder
