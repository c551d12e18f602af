"""C code generation framework: artifacts, formulation hashes, manifest, ``opvc codegen [--check]``.

An :class:`Artifact` is a name, a function producing ``{filename: text}`` and a function producing
the sha256 *formulation hash* (a canonical serialisation of the symbolic problem and of the casadi
Functions generated from it, plus :data:`GENERATOR_VERSION` and the casadi version).  All
registered artifacts (:data:`ARTIFACTS`, :func:`register_artifact`) are written by
:func:`generate` into ``generated/`` (package ``opvc_generated``) together with ``manifest.json``::

    {"generator": ..., "casadi": ..., "regenerate": "opvc codegen",
     "artifacts": {name: {"formulation_hash": ..., "files": {filename: sha256}}}}

Output is byte-identical on regeneration (no timestamps, sorted keys).  :func:`check` regenerates in
memory and compares byte for byte; it returns the list of problems (empty when up to date).

Adding an artifact (e.g. a TOPP solver)::

    register_artifact(Artifact("topp_ipopt", produce=lambda: {...}, formulation_hash=lambda: ...))
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import casadi as ca

from . import qp as _qp

#: bump when the emitted text changes for the same formulation (wrapper code, file layout, ...)
GENERATOR_VERSION = "opvc-codegen 1"
MANIFEST = "manifest.json"
REGENERATE_COMMAND = "opvc codegen"

#: horizons for which the OPVC QP solver is generated (N = 5 is the paper's, Table II)
QP_HORIZONS = (5, 10)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass
class Artifact:
    """One generated unit.  ``produce()`` -> ``{filename: text}`` (paths relative to the output
    directory, '/' separated); ``formulation_hash()`` -> hex sha256.  Both are evaluated lazily and
    cached (building casadi functions can take a while)."""

    name: str
    produce: Callable[[], dict[str, str]]
    formulation_hash: Callable[[], str]
    description: str = ""
    _files: dict[str, str] | None = field(default=None, repr=False)
    _hash: str | None = field(default=None, repr=False)

    def files(self) -> dict[str, str]:
        if self._files is None:
            self._files = dict(self.produce())
        return self._files

    def hash(self) -> str:
        if self._hash is None:
            self._hash = self.formulation_hash()
        return self._hash


ARTIFACTS: dict[str, Artifact] = {}


def register_artifact(artifact: Artifact, *, replace: bool = False) -> Artifact:
    if artifact.name in ARTIFACTS and not replace:
        raise ValueError(f"artifact {artifact.name!r} is already registered")
    ARTIFACTS[artifact.name] = artifact
    return artifact


def default_out_dir() -> Path:
    import opvc_generated

    return Path(opvc_generated.__file__).resolve().parent


# --------------------------------------------------------------------------- the OPVC QP artifact

_WRAPPER_C = """
/* ------------------------------------------------------------------------------------------
 * opvc convenience entry point (appended by opvc_codegen.codegen, not by CasADi).
 * Work arrays live on the stack (sizes from {name}_work, see the header): no malloc, no global
 * mutable state, reentrant and thread-safe.
 * ---------------------------------------------------------------------------------------- */
#ifndef {name}_SZ_ARG
#define {name}_SZ_ARG {sz_arg}
#define {name}_SZ_RES {sz_res}
#define {name}_SZ_IW {sz_iw}
#define {name}_SZ_W {sz_w}
#endif

CASADI_SYMBOL_EXPORT int {name}_solve(const casadi_real* a, const casadi_real* c, const casadi_real* w,
    casadi_real x_prev, const casadi_real* tau_min, const casadi_real* tau_max, casadi_real* x) {{
  const casadi_real* arg[{name}_SZ_ARG];
  casadi_real* res[{name}_SZ_RES];
  casadi_int iw[{name}_SZ_IW + 1];
  casadi_real work[{name}_SZ_W + 1];
  casadi_real xo = 0, st = 2;
  if (x == 0) return 2;
  *x = 0;
  if (a == 0 || c == 0 || w == 0 || tau_min == 0 || tau_max == 0) return 2;
  arg[0] = a; arg[1] = c; arg[2] = w; arg[3] = &x_prev; arg[4] = tau_min; arg[5] = tau_max;
  res[0] = &xo; res[1] = &st;
  if ({name}(arg, res, iw, work, 0) != 0) return 2;
  *x = xo;
  return (int) st;
}}
"""

_WRAPPER_H = """
/* ---- opvc convenience API (appended by opvc_codegen.codegen) ---------------------------- */
#ifdef __cplusplus
extern "C" {{
#endif
#define {name}_N {N}
#define {name}_NJ {nj}
#ifndef OPVC_QP_STATUS_OPTIMAL
#define OPVC_QP_STATUS_OPTIMAL 0
#define OPVC_QP_STATUS_INFEASIBLE 1
#define OPVC_QP_STATUS_INVALID_INPUT 2
#endif
/* a, c: double[{N}][{nj}] row-major (a[k][j]: joint j at point k); w: double[{N}];
 * tau_min, tau_max: double[{nj}].  Writes x = gamma^2 in [0, 1] (0 on invalid input) and
 * returns the status (OPVC_QP_STATUS_*).  NULL pointers give status 2. */
int {name}_solve(const casadi_real* a, const casadi_real* c, const casadi_real* w,
    casadi_real x_prev, const casadi_real* tau_min, const casadi_real* tau_max, casadi_real* x);
#ifdef __cplusplus
}} /* extern "C" */
#endif
"""


def _qp_function(N: int) -> ca.Function:
    return _qp.build_explicit_solver(N, name=f"opvc_qp_N{N}")


def _qp_hash(N: int) -> str:
    F = _qp.formulation(N)
    parts = [GENERATOR_VERSION, "casadi " + ca.__version__, f"N={N} nj={_qp.N_JOINTS}",
             F.function().serialize(), _qp_function(N).serialize(), _WRAPPER_C, _WRAPPER_H]
    return sha256_text("\n".join(parts))


def _qp_files(N: int) -> dict[str, str]:
    name = f"opvc_qp_N{N}"
    f = _qp_function(N)
    cg = ca.CodeGenerator(name, {"with_header": True, "casadi_int": "long long int", "casadi_real": "double"})
    cg.add(f)
    with tempfile.TemporaryDirectory() as td:
        cg.generate(td + os.sep)
        c_text = Path(td, name + ".c").read_text()
        h_text = Path(td, name + ".h").read_text()
    sz = {}
    for key in ("ARG", "RES", "IW", "W"):
        m = re.search(rf"#define {name}_SZ_{key} (\d+)", h_text)
        if not m:
            raise RuntimeError(f"casadi header lacks {name}_SZ_{key}")
        sz["sz_" + key.lower()] = int(m.group(1))
    c_text = c_text.rstrip("\n") + "\n" + _WRAPPER_C.format(name=name, **sz)
    guard = f"OPVC_{name.upper()}_H"
    h_text = (f"#ifndef {guard}\n#define {guard}\n" + h_text.rstrip("\n") + "\n"
              + _WRAPPER_H.format(name=name, N=N, nj=_qp.N_JOINTS) + f"#endif /* {guard} */\n")
    return {name + ".c": c_text, name + ".h": h_text}


def qp_artifact_name(N: int) -> str:
    return f"opvc_qp_N{N}"


for _N in QP_HORIZONS:
    register_artifact(Artifact(qp_artifact_name(_N), produce=(lambda N=_N: _qp_files(N)),
                               formulation_hash=(lambda N=_N: _qp_hash(N)),
                               description=f"explicit OPVC QP solver (33)-(36), N = {_N}"))


# --------------------------------------------------------------------------- other artifacts

#: modules of this package that define further artifacts through a ``register()`` function (called
#: lazily by generate/check so that importing this module stays cheap; missing modules are skipped)
OPTIONAL_ARTIFACT_MODULES = ("topp_codegen",)


def load_artifacts() -> dict[str, Artifact]:
    """Import the optional artifact modules, let them register, and return :data:`ARTIFACTS`."""
    for mod in OPTIONAL_ARTIFACT_MODULES:
        full = f"{__package__}.{mod}"
        try:
            m = importlib.import_module(full)
        except ModuleNotFoundError as exc:
            if exc.name == full:
                continue
            raise
        register = getattr(m, "register", None)
        if register is not None:
            register()
    return ARTIFACTS


# --------------------------------------------------------------------------- generate / check


def _manifest(artifacts: dict[str, Artifact]) -> str:
    data = {
        "generator": GENERATOR_VERSION,
        "casadi": ca.__version__,
        "regenerate": REGENERATE_COMMAND,
        "artifacts": {
            a.name: {"formulation_hash": a.hash(), "description": a.description,
                     "files": {fn: sha256_text(t) for fn, t in sorted(a.files().items())}}
            for a in artifacts.values()
        },
    }
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def expected_files(artifacts: dict[str, Artifact] | None = None) -> dict[str, str]:
    """All files (relative path -> text) that ``generate`` writes, manifest included."""
    artifacts = load_artifacts() if artifacts is None else artifacts
    out: dict[str, str] = {}
    for a in artifacts.values():
        for fn, text in a.files().items():
            if fn in out or fn == MANIFEST:
                raise ValueError(f"artifact {a.name!r}: file {fn!r} clashes with another artifact")
            out[fn] = text
    out[MANIFEST] = _manifest(artifacts)
    return out


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".")
    try:
        with os.fdopen(fd, "w", newline="\n") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def generate(out_dir: str | os.PathLike | None = None) -> list[str]:
    """Write all artifact files and the manifest into ``out_dir`` (default: the ``opvc_generated``
    package directory).  Unchanged files are not rewritten.  Returns the relative paths written."""
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    written = []
    for fn, text in expected_files().items():
        p = out / fn
        if p.exists() and p.read_bytes() == text.encode("utf-8"):
            continue
        _write_atomic(p, text)
        written.append(fn)
    return written


def check(out_dir: str | os.PathLike | None = None, deep: bool = True) -> list[str]:
    """Problems with the generated files in ``out_dir``: missing, stale or modified files and manifest
    mismatches.  Empty when up to date.

    ``deep=True`` (default) regenerates everything in memory and compares byte for byte.
    ``deep=False`` only compares the current formulation hashes with the manifest and the files'
    sha256 with the manifest (no code generation; the hashes include the generator version)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    problems = []
    if not deep:
        try:
            manifest = json.loads((out / MANIFEST).read_text())
        except FileNotFoundError:
            return [f"{MANIFEST}: missing"]
        except json.JSONDecodeError as exc:
            return [f"{MANIFEST}: corrupt ({exc})"]
        entries = manifest.get("artifacts", {})
        if manifest.get("generator") != GENERATOR_VERSION or manifest.get("casadi") != ca.__version__:
            problems.append(f"{MANIFEST}: stale (written by {manifest.get('generator')} / casadi "
                            f"{manifest.get('casadi')}, now {GENERATOR_VERSION} / casadi {ca.__version__})")
        for name, art in load_artifacts().items():
            entry = entries.get(name)
            if entry is None:
                problems.append(f"{MANIFEST}: stale (no entry for artifact {name})")
                continue
            if entry.get("formulation_hash") != art.hash():
                problems.append(f"{name}: stale (its formulation changed since generation)")
            for fn, digest in sorted(entry.get("files", {}).items()):
                p = out / fn
                if not p.exists():
                    problems.append(f"{fn}: missing")
                elif hashlib.sha256(p.read_bytes()).hexdigest() != digest:
                    problems.append(f"{fn}: modified (does not match {MANIFEST})")
        for name in sorted(set(entries) - set(ARTIFACTS)):
            problems.append(f"{MANIFEST}: stale (artifact {name} is no longer registered)")
        return problems
    for fn, text in expected_files().items():
        p = out / fn
        if not p.exists():
            problems.append(f"{fn}: missing")
        elif p.read_bytes() != text.encode("utf-8"):
            if fn == MANIFEST:
                problems.append(f"{fn}: stale (formulation or file hashes differ from the current generator)")
            else:
                problems.append(f"{fn}: stale or modified (differs from what the current formulation generates)")
    return problems


check_generated = check  # alias: main_codegen's parameter ``check`` shadows the function


def read_manifest(out_dir: str | os.PathLike | None = None) -> dict:
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    return json.loads((out / MANIFEST).read_text())


def main_codegen(check: bool = False, out_dir: str | os.PathLike | None = None) -> int:
    """Entry point of ``opvc codegen [--check]``: returns the process exit status (0 ok, 1 stale)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    if check:
        problems = check_generated(out)
        if problems:
            print(f"generated code in {out} is out of date:", file=sys.stderr)
            for p in problems:
                print(f"  {p}", file=sys.stderr)
            print(f"regenerate with: {REGENERATE_COMMAND}", file=sys.stderr)
            return 1
        print(f"generated code in {out} is up to date ({len(ARTIFACTS)} artifacts: {', '.join(ARTIFACTS)})")
        return 0
    written = generate(out)
    if written:
        for fn in written:
            print(f"wrote {out / fn}")
    else:
        print(f"generated code in {out} already up to date ({', '.join(ARTIFACTS)})")
    return 0
