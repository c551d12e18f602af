"""Build the generated C solvers (package ``opvc_generated``) into a cached shared library.

``build_qp_library(N)`` compiles ``opvc_qp_N<N>.c`` with the system C compiler
(``$CC``, else ``cc``, else ``gcc``; flags :data:`CFLAGS`, deliberately *without* ``-ffast-math``:
the solver relies on IEEE inf/NaN) into ``$OPVC_CACHE_DIR/<key>/`` (default ``~/.cache/opvc``), with
``key`` the sha256 of the sources and flags (a cached library is used without looking for a compiler).  The build goes to a temporary file in that
directory and is renamed into place (atomic: concurrent processes either find the finished library
or build their own copy and rename it over an identical one).

Before building, the generated sources are checked against ``manifest.json`` and the manifest's
formulation hash against the current symbolic formulation; any mismatch raises
:class:`~opvc_codegen.errors.CodegenError` telling to run ``opvc codegen``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

from opvc_codegen.errors import CodegenError

CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")
STALE = "generated/ is stale: run `opvc codegen`"


def find_compiler() -> str:
    """Absolute path of the C compiler: ``$CC`` if set and found, else ``cc``, else ``gcc``."""
    candidates = []
    cc_env = os.environ.get("CC")
    if cc_env:
        candidates.append(cc_env)
    candidates += ["cc", "gcc"]
    for cand in candidates:
        found = shutil.which(cand)
        if found:
            return found
    raise CodegenError("no C compiler found (looked for $CC, cc, gcc): install one, e.g. apt-get install gcc")


def cache_root() -> Path:
    env = os.environ.get("OPVC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "opvc"


def _generated_file(name: str, source_dir: str | os.PathLike | None = None) -> bytes:
    if source_dir is not None:
        res = Path(source_dir, name)
    else:
        res = resources.files("opvc_generated").joinpath(name)
    if not res.is_file():
        raise CodegenError(f"generated source {name} is missing from opvc_generated: run `opvc codegen`")
    return res.read_bytes()


def verify_generated(artifact: str, *, check_formulation: bool = True,
                     source_dir: str | os.PathLike | None = None) -> dict[str, bytes]:
    """Return ``{filename: bytes}`` of the artifact's generated files after checking them against
    ``manifest.json`` and (optionally) the manifest's formulation hash against the current one.
    ``source_dir`` replaces the installed ``opvc_generated`` package (tests, out-of-tree builds)."""
    try:
        manifest = json.loads(_generated_file("manifest.json", source_dir))
    except json.JSONDecodeError as exc:
        raise CodegenError(f"generated/manifest.json is corrupt ({exc}): run `opvc codegen`") from None
    entry = manifest.get("artifacts", {}).get(artifact)
    if entry is None:
        raise CodegenError(f"{STALE} (manifest.json has no artifact {artifact!r})")
    files = {}
    for fn, digest in sorted(entry.get("files", {}).items()):
        data = _generated_file(fn, source_dir)
        if hashlib.sha256(data).hexdigest() != digest:
            raise CodegenError(f"{STALE} ({fn} does not match manifest.json)")
        files[fn] = data
    if check_formulation:
        from opvc_codegen import codegen

        art = codegen.ARTIFACTS.get(artifact)
        if art is None:
            raise CodegenError(f"no artifact {artifact!r} is registered in opvc_codegen.codegen")
        if art.hash() != entry.get("formulation_hash"):
            raise CodegenError(f"{STALE} (the formulation of {artifact} changed since generation)")
    return files


def build_library(artifact: str, c_file: str, *, check_formulation: bool = True,
                  source_dir: str | os.PathLike | None = None) -> Path:
    """Compile ``c_file`` of ``artifact`` into a cached shared library and return its path."""
    files = verify_generated(artifact, check_formulation=check_formulation, source_dir=source_dir)
    if c_file not in files:
        raise CodegenError(f"{STALE} ({c_file} is not listed for {artifact} in manifest.json)")
    h = hashlib.sha256()
    for fn, data in sorted(files.items()):
        h.update(fn.encode() + b"\0" + data + b"\0")
    h.update(("\0".join(CFLAGS)).encode())
    key = h.hexdigest()[:24]
    out_dir = cache_root() / key
    lib = out_dir / f"lib{artifact}.so"
    if lib.is_file():  # a finished build (only ever renamed into place complete)
        return lib
    cc = find_compiler()
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".build-") as td:
        for fn, data in files.items():
            Path(td, fn).write_bytes(data)
        tmp_lib = Path(td, lib.name)
        cmd = [cc, *CFLAGS, "-o", str(tmp_lib), str(Path(td, c_file)), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise CodegenError(f"could not run the C compiler {cc}: {exc}") from None
        if proc.returncode != 0:
            tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
            raise CodegenError(f"compiling {c_file} failed ({' '.join(cmd)}):\n{tail}")
        os.replace(tmp_lib, lib)
    return lib


def build_qp_library(N: int = 5, source_dir: str | os.PathLike | None = None) -> Path:
    """Shared library of the generated OPVC QP solver for horizon N (built on first use)."""
    from opvc_codegen import codegen

    name = codegen.qp_artifact_name(N)
    if name not in codegen.ARTIFACTS:
        avail = ", ".join(str(n) for n in codegen.QP_HORIZONS)
        raise CodegenError(f"no generated OPVC QP solver for N={N} (available: N = {avail}); add N to "
                           "QP_HORIZONS in opvc_codegen/codegen.py and run `opvc codegen`")
    return build_library(name, f"{name}.c", source_dir=source_dir)
