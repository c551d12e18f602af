"""One pipeline for every generated C library: describe → generate → build → load.

An :class:`Artifact` describes one generated unit: its files, the C file to compile, what it links
(``"libm"``: self-contained C; ``"casadi-fatrop"``: casadi's fatrop headers and the casadi wheel's
``libfatrop``/``libblasfeo``), the symbols it exports and the sha256 *formulation hash* of the
symbolic problem it comes from. On the generating side (:mod:`opvc_codegen.codegen`) ``produce``
and ``formulation`` compute the files and the hash; on the loading side the same description is
read back from ``manifest.json`` (:func:`describe`), so building and loading never rebuild a
symbolic formulation.

Rules (the same for every artifact):

* staleness: every source must match its sha256 in ``manifest.json``; the library's exported
  ``<name>_formulation_hash()`` must equal the manifest's formulation hash;
* cache key (:func:`cache_key`): sha256 of the sources, the flags and the compiler identity
  (path and ``--version`` banner); the library lands in ``$OPVC_CACHE_DIR/<key>/`` (default
  ``~/.cache/opvc``), built in a temporary directory and renamed into place (atomic);
* dependencies: a ``"libm"`` artifact needs no casadi at all; a ``"casadi-fatrop"`` artifact needs
  exactly the casadi version it was generated with (recorded in the manifest), else
  :class:`CasadiVersionError`.

C wrapper and header templates are files in ``opvc_codegen/templates/`` filled by :func:`fill`.
This module is imported by both sides (``opvc_runtime`` loads through it); it never imports
``opvc_runtime``.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Callable

from .errors import CodegenError

MANIFEST = "manifest.json"
REGENERATE = "opvc codegen"
STALE = f"generated/ is stale: run `{REGENERATE}`"
#: compile flags of every library, deliberately without -ffast-math (the solvers rely on IEEE
#: inf/NaN)
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")
#: extra compile flags from the environment, appended after :data:`CFLAGS` and part of the cache
#: key (e.g. ``OPVC_CFLAGS="-O3 -march=native -ffp-contract=fast"``, as .ci/portability builds)
CFLAGS_ENV = "OPVC_CFLAGS"
LINKS = ("libm", "casadi-fatrop")
TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"


class CasadiVersionError(CodegenError):
    """The installed casadi is not the one a casadi-linked artifact was generated against."""


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_text(text: str) -> str:
    return sha256_bytes(text.encode("utf-8"))


@lru_cache(maxsize=None)
def template(name: str) -> str:
    """Text of ``opvc_codegen/templates/<name>``."""
    return (TEMPLATE_DIR / name).read_text(encoding="utf-8")


def fill(name: str, **values) -> str:
    """Template ``name`` with every ``@KEY@`` replaced by ``values[KEY]``."""
    text = template(name)
    for k, v in values.items():
        text = text.replace(f"@{k}@", str(v))
    return text


def installed_casadi_version() -> str:
    import casadi

    return str(casadi.__version__)


@dataclass
class Artifact:
    """One generated library: files, C file, link kind, exported symbols, formulation hash.

    Generating side: ``produce() -> {filename: text}`` and ``formulation() -> hex sha256`` (both
    evaluated lazily, once). Loading side (:func:`describe`): ``formulation_hash``, ``digests``
    (filename -> sha256) and ``casadi`` (the generating version) come from the manifest.
    """

    name: str
    c_file: str
    exports: tuple[str, ...]
    links: str = "libm"
    description: str = ""
    produce: Callable[[], dict[str, str]] | None = field(default=None, repr=False)
    formulation: Callable[[], str] | None = field(default=None, repr=False)
    formulation_hash: str | None = None
    digests: dict[str, str] | None = None
    casadi: str | None = None
    _files: dict[str, str] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.links not in LINKS:
            raise ValueError(f"artifact {self.name!r}: links must be one of {LINKS}, got {self.links!r}")

    def files(self) -> dict[str, str]:
        if self._files is None:
            if self.produce is None:
                raise CodegenError(f"artifact {self.name!r} has no generator (read from the manifest)")
            self._files = dict(self.produce())
        return self._files

    def hash(self) -> str:
        if self.formulation_hash is None:
            if self.formulation is None:
                raise CodegenError(f"artifact {self.name!r} has no formulation hash")
            self.formulation_hash = self.formulation()
        return self.formulation_hash

    def manifest_entry(self, casadi_version: str) -> dict:
        entry = {"formulation_hash": self.hash(), "description": self.description,
                 "c_file": self.c_file, "links": self.links, "exports": list(self.exports),
                 "files": {fn: sha256_text(t) for fn, t in sorted(self.files().items())}}
        if self.links == "casadi-fatrop":
            entry["casadi"] = casadi_version  # the exact version the library must link against
        return entry

    @property
    def kind(self) -> str:
        """"QP", "TOPP", ... from the name ``opvc_<kind>_...`` (for messages)."""
        parts = self.name.split("_")
        return parts[1].upper() if len(parts) > 2 and parts[0] == "opvc" else self.name

    # -- dependencies and flags ------------------------------------------------------------
    def check_dependencies(self) -> None:
        """Raise :class:`CasadiVersionError` if a casadi-linked artifact meets another casadi."""
        if self.links != "casadi-fatrop" or self.casadi is None:
            return
        have = installed_casadi_version()
        if have != self.casadi:
            raise CasadiVersionError(
                f"the generated {self.kind} solver ({self.name}) needs casadi=={self.casadi} "
                f"(installed: {have}); "
                f"pip install casadi=={self.casadi} or regenerate with {REGENERATE}")

    def flags(self) -> tuple[list[str], list[str]]:
        """(compile flags, link flags) beyond :data:`CFLAGS`."""
        return _link_flags(self.links)


def _link_flags(links: str) -> tuple[list[str], list[str]]:
    """(compile flags, link flags) beyond :data:`CFLAGS` of a link kind of :data:`LINKS`."""
    if links == "libm":
        return [], ["-lm"]
    import casadi

    d = os.path.dirname(casadi.__file__)
    return ([f"-I{os.path.join(d, 'include')}"],
            [f"-L{d}", "-lfatrop", "-lblasfeo", f"-Wl,-rpath,{d}", "-lm"])


# ------------------------------------------------------------------------------- manifest side


def generated_dir() -> Path:
    """Directory of the installed ``opvc_generated`` package."""
    return Path(str(resources.files("opvc_generated"))).resolve()


def _source(name: str, source_dir: str | os.PathLike | None) -> bytes:
    p = Path(source_dir, name) if source_dir is not None else generated_dir() / name
    if not p.is_file():
        raise CodegenError(f"generated source {name} is missing from {p.parent}: run `{REGENERATE}`")
    return p.read_bytes()


def read_manifest(source_dir: str | os.PathLike | None = None) -> dict:
    try:
        return json.loads(_source(MANIFEST, source_dir))
    except json.JSONDecodeError as exc:
        raise CodegenError(f"generated/{MANIFEST} is corrupt ({exc}): run `{REGENERATE}`") from None


def describe(name: str, source_dir: str | os.PathLike | None = None) -> Artifact:
    """The :class:`Artifact` ``name`` as recorded in the manifest (no symbolic work)."""
    entry = read_manifest(source_dir).get("artifacts", {}).get(name)
    if entry is None or "c_file" not in entry:
        raise CodegenError(f"{STALE} ({MANIFEST} has no artifact {name!r})")
    return Artifact(name=name, c_file=entry["c_file"], exports=tuple(entry.get("exports", ())),
                    links=entry.get("links", "libm"), description=entry.get("description", ""),
                    formulation_hash=entry["formulation_hash"], digests=dict(entry["files"]),
                    casadi=entry.get("casadi"))


def sources(art: Artifact, source_dir: str | os.PathLike | None = None) -> dict[str, bytes]:
    """``{filename: bytes}`` of the artifact's files, each checked against its manifest sha256."""
    files = {}
    for fn, digest in sorted((art.digests or {}).items()):
        data = _source(fn, source_dir)
        if sha256_bytes(data) != digest:
            raise CodegenError(f"{STALE} ({fn} does not match {MANIFEST})")
        files[fn] = data
    if art.c_file not in files:
        raise CodegenError(f"{STALE} ({art.c_file} is not listed for {art.name} in {MANIFEST})")
    return files


# ------------------------------------------------------------------------------- build


def find_compiler() -> str:
    """Absolute path of the C compiler: ``$CC`` if set and found, else ``cc``, else ``gcc``."""
    cands = ([os.environ["CC"]] if os.environ.get("CC") else []) + ["cc", "gcc"]
    for cand in cands:
        found = shutil.which(cand)
        if found:
            return found
    raise CodegenError("no C compiler found (looked for $CC, cc, gcc): install one, e.g. apt-get install gcc")


@lru_cache(maxsize=8)
def compiler_identity(cc: str) -> str:
    """The compiler's path and first ``--version`` line (part of the cache key)."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        banner = (out.stdout or out.stderr).strip().splitlines()[:1]
    except (OSError, subprocess.SubprocessError):
        banner = []
    return cc + "\0" + (banner[0] if banner else "")


def cache_root() -> Path:
    env = os.environ.get("OPVC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "opvc"


def cache_key(files: dict[str, bytes], flags: list[str], compiler: str) -> str:
    """The one cache-key rule: sha256 of the sources, the flags and the compiler identity."""
    h = hashlib.sha256()
    for fn, data in sorted(files.items()):
        h.update(fn.encode() + b"\0" + data + b"\0")
    h.update("\0".join(flags).encode() + b"\0")
    h.update(compiler.encode())
    return h.hexdigest()[:24]


def check_cache_writable() -> Path:
    """The build cache root, created if needed; a one-line :class:`CodegenError` naming
    ``$OPVC_CACHE_DIR`` when it cannot be written (checked before any compiling)."""
    root = cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=root, prefix=".probe-"):
            pass
    except OSError as exc:
        raise CodegenError(f"the build cache {root} cannot be written ({exc.strerror or exc}): set "
                           "OPVC_CACHE_DIR to a writable folder") from None
    return root


def build(name: str, source_dir: str | os.PathLike | None = None) -> tuple[Path, float]:
    """Compile artifact ``name`` into the cache; returns (library path, compile seconds, 0 when
    cached). Raises :class:`CodegenError` (stale sources, no compiler, compile error) and
    :class:`CasadiVersionError`."""
    art = describe(name, source_dir)
    art.check_dependencies()
    return build_sources(name, sources(art, source_dir), art.c_file, art.links)


def build_sources(name: str, files: dict[str, bytes], c_file: str,
                  links: str = "libm") -> tuple[Path, float]:
    """The one compile function: ``files`` (``{filename: bytes}``, ``c_file`` among them) into
    ``$OPVC_CACHE_DIR/<cache_key>/lib<name>.so`` with :data:`CFLAGS` and the link flags of
    ``links``; (library path, compile seconds, 0 when cached). A file lock per cache folder: a
    second process wanting the same library waits and reuses it."""
    if links not in LINKS:
        raise ValueError(f"links must be one of {LINKS}, got {links!r}")
    cc = find_compiler()
    cflags, ldflags = _link_flags(links)
    cflags = [*cflags, *extra_cflags()]
    flags = [*CFLAGS, *cflags, *ldflags]
    out_dir = cache_root() / cache_key(files, flags, compiler_identity(cc))
    lib = out_dir / f"lib{name}.so"
    if lib.is_file():  # a finished build (only ever renamed into place complete)
        return lib, 0.0
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / ".lock", "w") as lock:  # another process building it: wait, then reuse
        import fcntl

        fcntl.flock(lock, fcntl.LOCK_EX)
        if lib.is_file():
            return lib, 0.0
        return lib, _compile(files, c_file, cc, cflags, ldflags, lib)


def extra_cflags() -> list[str]:
    """The compile flags of ``$OPVC_CFLAGS`` (split as a shell splits words), checked to be flags."""
    import shlex

    extra = shlex.split(os.environ.get(CFLAGS_ENV, ""))
    bad = [f for f in extra if not f.startswith("-")]
    if bad:
        raise CodegenError(f"{CFLAGS_ENV} holds {bad[0]!r}, not a compiler flag: give flags only, "
                           f"e.g. {CFLAGS_ENV}='-O3 -march=native'")
    return extra


def _compile(files: dict[str, bytes], c_file: str, cc: str, cflags, ldflags, lib: Path) -> float:
    """Compile ``c_file`` of ``files`` into ``lib`` (temporary directory, then renamed into
    place); seconds."""
    out_dir = lib.parent
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".build-") as td:
        for fn, data in files.items():
            Path(td, fn).write_bytes(data)
        tmp_lib = Path(td, lib.name)
        cmd = [cc, *CFLAGS, *cflags, "-o", str(tmp_lib), str(Path(td, c_file)), *ldflags]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise CodegenError(f"could not run the C compiler {cc}: {exc}; install one, e.g. "
                               "apt-get install gcc") from None
        if proc.returncode != 0:
            tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
            raise CodegenError(f"compiling {c_file} failed ({' '.join(cmd)}):\n{tail}")
        os.replace(tmp_lib, lib)
    return time.perf_counter() - t0


# ------------------------------------------------------------------------------- load


@dataclass
class Loaded:
    """A loaded artifact: its description, the ctypes library, its path and compile seconds."""

    artifact: Artifact
    lib: ctypes.CDLL
    path: Path
    compile_time_s: float


def load(name: str, source_dir: str | os.PathLike | None = None,
         library: str | os.PathLike | None = None) -> Loaded:
    """Build (or find in the cache) and load artifact ``name`` with ctypes; check that it exports
    the manifest's symbols and that its ``<name>_formulation_hash()`` equals the manifest's.
    ``library`` loads a given shared library instead of building (checked the same way)."""
    art = describe(name, source_dir)
    if library is None:
        path, seconds = build(name, source_dir)
    else:
        art.check_dependencies()
        path, seconds = Path(library), 0.0
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise CodegenError(f"cannot load the {name} library {path}: {exc}") from None
    missing = [s for s in art.exports if not hasattr(lib, s)]
    if missing:
        raise CodegenError(f"library {path} lacks {', '.join(missing)} (not a {name} library, or "
                           f"stale): run `{REGENERATE}`")
    fh = getattr(lib, f"{name}_formulation_hash")
    fh.restype = ctypes.c_char_p
    fh.argtypes = []
    have = fh().decode()
    if have != art.formulation_hash:
        raise CodegenError(f"library {path} was built from formulation {have[:12]}…, {MANIFEST} "
                           f"says {art.formulation_hash[:12]}…: {STALE}")
    return Loaded(artifact=art, lib=lib, path=path, compile_time_s=seconds)
