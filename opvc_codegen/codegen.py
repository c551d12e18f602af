"""Generation side of the artifact pipeline: registry, formulation hashes, manifest, ``opvc codegen``.

Every generated unit is an :class:`opvc_codegen.artifacts.Artifact` (files, C file, link kind,
exported symbols, formulation hash) registered in :data:`ARTIFACTS`. The formulation hash is the
sha256 of a canonical serialisation of the symbolic problem and of the casadi Functions generated
from it, plus :data:`GENERATOR_VERSION` and the wrapper templates; it does NOT include the casadi
version (the manifest records it as information, and as the exact version a casadi-linked
artifact needs). :func:`generate` writes all artifacts into ``generated/`` (package
``opvc_generated``) with ``manifest.json``::

    {"generator": ..., "casadi": ..., "regenerate": "opvc codegen",
     "artifacts": {name: {"formulation_hash", "description", "c_file", "links", "exports",
                          "files": {filename: sha256}, ["casadi"]}}}

Output is byte-identical on regeneration (no timestamps, sorted keys). :func:`check` regenerates in
memory and compares byte for byte; under another casadi than the manifest's it only checks the
files against the manifest and warns that regenerating would give different bytes.

Adding an artifact::

    register_artifact(Artifact("name", c_file="name.c", exports=("name_formulation_hash", ...),
                               produce=lambda: {...}, formulation=lambda: ...))
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import sys
import tempfile
import functools
from functools import lru_cache
from pathlib import Path
from typing import Callable

import casadi as ca

from . import qp as _qp
from . import qp_explicit as _qpx
from .defaults import N_JOINTS, OPVC_N
from .errors import REGENERATE
from .artifacts import MANIFEST, Artifact, fill, generated_dir, read_manifest, sha256_text, template  # noqa: F401

#: bump when the emitted text changes for the same formulation (wrapper code, file layout, ...)
GENERATOR_VERSION = "opvc-codegen 2"
CASADI_WARNING = "regenerating with this casadi would give different bytes"

#: horizons for which the OPVC QP solver is generated (N = 5 is the paper's, Table II)
QP_HORIZONS = (OPVC_N, 10)

#: the committed artifacts (``generated/``, its manifest, ``opvc codegen [--check]``)
ARTIFACTS: dict[str, Artifact] = {}
#: the built-in artifacts generated on first use into the build cache (name -> the folder of its
#: sources and manifest, written by the first call): known to ``opvc build``, not committed
ON_DEMAND: dict[str, Callable[[], Path]] = {}


def register_artifact(artifact: Artifact, *, replace: bool = False) -> Artifact:
    if artifact.name in ARTIFACTS and not replace:
        raise ValueError(f"artifact {artifact.name!r} is already registered")
    ARTIFACTS[artifact.name] = artifact
    return artifact


def register_on_demand(name: str, source_dir: Callable[[], Path]) -> None:
    """Register a built-in artifact generated on first use (idempotent)."""
    ON_DEMAND.setdefault(name, source_dir)


default_out_dir = generated_dir


# --------------------------------------------------------------------------- the OPVC QP artifact

QP_TEMPLATES = ("qp_wrapper.c", "qp_wrapper.h")
#: the robust OPVC's QP (per-row bounds and x <= x_b, :func:`opvc_codegen.qp.formulation` with
#: both options): its own wrapper templates (the C entry point has two more arguments)
QP_ROWS_TEMPLATES = ("qp_rows_wrapper.c", "qp_rows_wrapper.h")
#: horizons for which the robust OPVC's QP is generated (opvc_robust's default N = 5)
QP_ROWS_HORIZONS = (OPVC_N,)


#: joint counts of the built-in QPs: the built-in robots' (Panda and xArm7 7, UR5 6). n = 7 keeps
#: the names ``opvc_qp_N<N>`` / ``opvc_qp_rows_N<N>`` (and their bytes); other n are
#: ``opvc_qp_n<n>_N<N>`` / ``opvc_qp_rows_n<n>_N<N>``. A robot with another joint count gets its
#: QPs generated on first use as well (:func:`qp_source_dir`).
QP_JOINT_COUNTS = (N_JOINTS, 6)
#: the QPs committed in ``generated/`` as (N, rows, n): the paper's (the Panda, N = 5, Table II);
#: every other built-in QP is generated on first use into the build cache (generated/README.md,
#: "What is committed")
COMMITTED_QPS = ((OPVC_N, False, N_JOINTS),)


def _qp_templates(rows: bool) -> tuple[str, str]:
    return QP_ROWS_TEMPLATES if rows else QP_TEMPLATES


def _qp_function(N: int, rows: bool = False, n: int = _qp.N_JOINTS) -> ca.Function:
    """The QP's explicit solver (built once per process by ``qp_explicit.build_explicit_solver``): its hash
    and its C text both need it."""
    return _qpx.build_explicit_solver(N, name=_qp.qp_name(N, rows, rows, n), row_bounds=rows,
                                      x_bound=rows, n=n)


def _qp_hash(N: int, rows: bool = False, n: int = _qp.N_JOINTS) -> str:
    F = _qp.formulation(N, rows, rows, n)
    head = f"N={N} nj={n}" + (" row_bounds x_bound" if rows else "")
    parts = [GENERATOR_VERSION, head, F.function().serialize(),
             _qp_function(N, rows, n).serialize(), *(template(t) for t in _qp_templates(rows))]
    return sha256_text("\n".join(parts))


def _qp_files(N: int, rows: bool = False, n: int = _qp.N_JOINTS, art: Artifact | None = None) -> dict[str, str]:
    name = _qp.qp_name(N, rows, rows, n)
    f = _qp_function(N, rows, n)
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
        sz["SZ_" + key] = int(m.group(1))
    hsh = (art or ARTIFACTS[name]).hash()
    tc, th = _qp_templates(rows)
    c_text = c_text.rstrip("\n") + "\n" + fill(tc, NAME=name, HASH=hsh, **sz)
    guard = f"OPVC_{name.upper()}_H"
    h_text = (f"#ifndef {guard}\n#define {guard}\n" + h_text.rstrip("\n") + "\n"
              + fill(th, NAME=name, N=N, NJ=n, HASH=hsh)
              + f"#endif /* {guard} */\n")
    return {name + ".c": c_text, name + ".h": h_text}


def qp_artifact(N: int, rows: bool = False, n: int = _qp.N_JOINTS) -> Artifact:
    """The :class:`Artifact` of the QP for horizon N and n joints (not registered)."""
    name = _qp.qp_name(N, rows, rows, n)
    holder: dict[str, Artifact] = {}
    joints = "" if n == _qp.N_JOINTS else f", n = {n} joints"
    art = Artifact(
        name, c_file=f"{name}.c", links="libm",
        exports=(name, f"{name}_work", f"{name}_n_in", f"{name}_sparsity_in", f"{name}_solve",
                 f"{name}_formulation_hash"),
        produce=lambda: _qp_files(N, rows, n, holder["a"]), formulation=lambda: _qp_hash(N, rows, n),
        description=(f"explicit robust-OPVC QP solver (33)-(36) with per-row bounds and x <= x_b, N = {N}"
                     if rows else f"explicit OPVC QP solver (33)-(36), N = {N}") + joints)
    holder["a"] = art
    return art


def qp_source_dir(N: int, rows: bool = False, n: int = _qp.N_JOINTS) -> Path | None:
    """Where the QP for horizon N and n joints is: ``None`` (the committed ``generated/``) when it
    is committed, else a folder of the build cache holding its generated sources and their
    manifest, written on first use (a progress line on stderr; a few seconds of code generation)
    and keyed by :func:`_qp_source_key`, so a changed generator regenerates."""
    if _qp.qp_name(N, rows, rows, n) in ARTIFACTS:
        return None
    from .artifacts import cache_root

    return _cached_qp_source_dir(int(N), bool(rows), int(n), str(cache_root()))


def _qp_source_key(name: str) -> str:
    """What a QP generated on first use depends on, without symbolic work: the generator (the QP
    modules, this module, the templates) and the casadi version."""
    here = Path(__file__).resolve().parent
    files = [*sorted(here.glob("qp*.py")), here / "codegen.py"]
    parts = [GENERATOR_VERSION, name, ca.__version__, *(f.read_text() for f in files),
             *(template(t) for t in QP_TEMPLATES + QP_ROWS_TEMPLATES)]
    return sha256_text("\n".join(parts))[:16]


@lru_cache(maxsize=None)
def _cached_qp_source_dir(N: int, rows: bool, n: int, root: str) -> Path:
    """:func:`qp_source_dir` once per process and cache root."""
    name = _qp.qp_name(N, rows, rows, n)
    out = Path(root) / "generated" / f"{name}-{_qp_source_key(name)}"
    if (out / MANIFEST).is_file():
        return out
    return generate_on_first_use(qp_artifact(N, rows, n), out,
                                 f"the OPVC QP solver {name} (n = {n} joints, N = {N})")


for _n in QP_JOINT_COUNTS:
    for _rows, _horizons in ((False, QP_HORIZONS), (True, QP_ROWS_HORIZONS)):
        for _N in _horizons:
            if (_N, _rows, _n) in COMMITTED_QPS:
                register_artifact(qp_artifact(_N, _rows, _n))
            else:
                register_on_demand(_qp.qp_name(_N, _rows, _rows, _n),
                                   functools.partial(qp_source_dir, _N, _rows, _n))


def generate_on_first_use(art: Artifact, out: Path, what: str) -> Path:
    """Write ``art``'s files and a manifest of it alone into the folder ``out`` of the build cache
    (a progress line on stderr naming ``what``), atomically: written in a temporary folder and
    renamed into place, so concurrent processes are safe. Returns ``out``."""
    print(f"opvc: generating {what} on first use into {out} …", file=sys.stderr, flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{art.name}-") as td:
        files = expected_files({art.name: art})
        for fn, text in files.items():
            write_atomic(Path(td, fn), text)
        try:
            os.replace(td, out)
        except OSError:  # another process finished first: its files are the same
            if not (out / MANIFEST).is_file():
                raise
        os.makedirs(td, exist_ok=True)  # TemporaryDirectory cleans up its (now moved) folder
    return out


def locate_qp(N: int, rows: bool = False, n: int = _qp.N_JOINTS) -> tuple[str, Path | None]:
    """(artifact name, source folder) of the QP for horizon N and n joints: folder ``None``
    (``generated/``) for a committed one, a folder of the build cache for any other
    (:func:`qp_source_dir`, generated on first use), a one-line :class:`CodegenError` for an N
    that is not built in for the joint counts of :data:`QP_JOINT_COUNTS`. The one resolver of a
    QP's name: :func:`load_qp` loads through it."""
    from .errors import CodegenError

    name = _qp.qp_name(N, rows, rows, n)
    if n in QP_JOINT_COUNTS and name not in ARTIFACTS and name not in ON_DEMAND:
        key, hs = ("QP_ROWS_HORIZONS", QP_ROWS_HORIZONS) if rows else ("QP_HORIZONS", QP_HORIZONS)
        what = "robust-OPVC QP solver" if rows else "OPVC QP solver"
        raise CodegenError(f"no generated {what} for N={N} (available: N = "
                           f"{', '.join(map(str, hs))}); add N to {key} in opvc_codegen/codegen.py "
                           "and run `opvc codegen`")
    return name, qp_source_dir(N, rows, n)


def load_qp(N: int, rows: bool = False, n: int = _qp.N_JOINTS, library: str | os.PathLike | None = None):
    """The QP for horizon N and n joints (:func:`locate_qp`) built and loaded by
    :func:`opvc_codegen.artifacts.load` (``library``: a given shared library instead): an
    :class:`~opvc_codegen.artifacts.Loaded`, whose ``function()`` is the solver's CasADi function."""
    from .artifacts import load

    name, source_dir = locate_qp(N, rows, n)
    return load(name, source_dir, library=library)


# --------------------------------------------------------------------------- other artifacts

#: modules of this package that define further artifacts through a ``register()`` function (called
#: lazily by generate/check so that importing this module stays cheap; missing modules are skipped)
OPTIONAL_ARTIFACT_MODULES = ("topp_codegen", "topp_fast", "step", "replan_codegen")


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
        "regenerate": REGENERATE,
        "artifacts": {a.name: a.manifest_entry(ca.__version__) for a in artifacts.values()},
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


def write_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder: readers never see half a file."""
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
        write_atomic(p, text)
        written.append(fn)
    return written


def _files_match_manifest(out: Path, manifest: dict) -> list[str]:
    """Problems of the files in ``out`` against the manifest's sha256 (no code generation)."""
    problems = []
    entries = manifest.get("artifacts", {})
    for name in load_artifacts():
        entry = entries.get(name)
        if entry is None:
            problems.append(f"{MANIFEST}: stale (no entry for artifact {name})")
            continue
        for fn, digest in sorted(entry.get("files", {}).items()):
            p = out / fn
            if not p.exists():
                problems.append(f"{fn}: missing")
            elif hashlib.sha256(p.read_bytes()).hexdigest() != digest:
                problems.append(f"{fn}: modified (does not match {MANIFEST})")
    for name in sorted(set(entries) - set(ARTIFACTS)):
        problems.append(f"{MANIFEST}: stale (artifact {name} is no longer registered)")
    return problems


def check(out_dir: str | os.PathLike | None = None, deep: bool = True,
          warnings: list[str] | None = None) -> list[str]:
    """Problems with the generated files in ``out_dir``: missing, stale or modified files and manifest
    mismatches.  Empty when up to date.

    ``deep=True`` (default) regenerates everything in memory and compares byte for byte — unless the
    installed casadi differs from the manifest's: then its generated code may legitimately differ,
    so only the files are checked against the manifest and :data:`CASADI_WARNING` is appended to
    ``warnings``. ``deep=False`` compares the current formulation hashes and the files' sha256 with
    the manifest."""
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    try:
        manifest = json.loads((out / MANIFEST).read_text())
    except FileNotFoundError:
        return [f"{MANIFEST}: missing"]
    except json.JSONDecodeError as exc:
        return [f"{MANIFEST}: corrupt ({exc})"]
    if manifest.get("casadi") != ca.__version__:
        if warnings is not None:
            warnings.append(f"generated/ was written with casadi {manifest.get('casadi')}, installed "
                            f"{ca.__version__}: {CASADI_WARNING} (loading is not affected)")
        return _files_match_manifest(out, manifest)
    if not deep:
        problems = _files_match_manifest(out, manifest)
        if manifest.get("generator") != GENERATOR_VERSION:
            problems.append(f"{MANIFEST}: stale (written by {manifest.get('generator')}, now "
                            f"{GENERATOR_VERSION})")
        entries = manifest.get("artifacts", {})
        for name, art in ARTIFACTS.items():
            if name in entries and entries[name].get("formulation_hash") != art.hash():
                problems.append(f"{name}: stale (its formulation changed since generation)")
        return problems
    problems = []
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


def main_codegen(check: bool = False, out_dir: str | os.PathLike | None = None) -> int:
    """Entry point of ``opvc codegen [--check]``: returns the process exit status (0 ok, 1 stale)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    if check:
        warnings: list[str] = []
        problems = check_generated(out, warnings=warnings)
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
        if problems:
            print(f"generated code in {out} is out of date:", file=sys.stderr)
            for p in problems:
                print(f"  {p}", file=sys.stderr)
            print(f"regenerate with: {REGENERATE}", file=sys.stderr)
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
