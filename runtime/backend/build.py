"""Build the generated C solvers (package ``opvc_generated``): the runtime's names for the one
pipeline of :mod:`opvc_codegen.artifacts` (cache key, staleness rule, compiler and casadi checks
are defined there), and :func:`build_all`, the visible build step ``opvc build``: every built-in
library (the committed ones and those generated on first use) compiled into the cache at once, so
that no first use (a test, a run) pays for it."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from opvc_codegen.artifacts import (CFLAGS, STALE, build, cache_root, check_cache_writable, describe,  # noqa: F401
                                    find_compiler, read_manifest, sources)
from opvc_codegen.defaults import OPVC_N
from opvc_codegen.errors import CodegenError


def build_qp_library(N: int = OPVC_N, source_dir: str | os.PathLike | None = None) -> Path:
    """Shared library of the generated OPVC QP solver for horizon N (built on first use; the name
    and its errors: :func:`opvc_codegen.codegen.locate_qp`)."""
    from opvc_codegen import codegen

    name, found = codegen.locate_qp(N)
    return build(name, source_dir or found)[0]


# ------------------------------------------------------------------------------ `opvc build`


@dataclass(frozen=True)
class Built:
    """One library of :func:`build_all`: its name, path and compile seconds (0: it was cached)."""

    name: str
    path: Path
    compile_s: float

    @property
    def cached(self) -> bool:
        return self.compile_s == 0.0


def committed_libraries(only: str | None = None) -> list[str]:
    """Names of every committed library: the artifacts of ``generated/manifest.json``; ``only``
    keeps the names matching one of its comma-separated shell patterns (``fnmatch``:
    ``opvc_qp_*,opvc_step_panda_ct``), a one-line error when a pattern matches none."""
    return _matching(sorted(read_manifest().get("artifacts", {})), only)


def builtin_libraries(only: str | None = None) -> list[str]:
    """Names of every built-in library: the committed ones and those generated on first use
    (:data:`opvc_codegen.codegen.ON_DEMAND`); ``only`` as in :func:`committed_libraries`."""
    from opvc_codegen import codegen

    codegen.load_artifacts()
    return _matching(sorted({*read_manifest().get("artifacts", {}), *codegen.ON_DEMAND}), only)


def _matching(names: list[str], only: str | None) -> list[str]:
    from fnmatch import fnmatchcase

    if only is None:
        return names
    patterns = [p.strip() for p in only.split(",") if p.strip()]
    for p in patterns or [only]:
        if not any(fnmatchcase(n, p) for n in names):
            raise CodegenError(f"--only {p!r} matches no library (names: opvc_qp_N5, opvc_step_panda_ct, "
                               "...; shell patterns such as 'opvc_qp_*', comma-separated)")
    return [n for n in names if any(fnmatchcase(n, p) for p in patterns)]


def build_all(only: str | None = None, workers: int | None = None,
              report: Callable[[Built], None] | None = None) -> list[Built]:
    """Compile every built-in library (:func:`builtin_libraries`) into the build cache, the
    compiles in parallel over ``workers`` threads (default ``os.cpu_count()``; each waits on its
    compiler subprocess, and ``artifacts.build`` holds a file lock per cache folder), skipping
    what is cached. The compiler, a writable cache, every source against the manifest and the
    casadi of a casadi-linked artifact are checked first (one-line :class:`CodegenError`); the
    sources of a library generated on first use are generated first (one after the other, a
    progress line each, unless already in the cache). ``report`` is called with each
    :class:`Built` as it finishes; the result is in the order of the names."""
    from opvc_codegen import codegen

    names = builtin_libraries(only)
    find_compiler()
    check_cache_writable()
    folder = {n: codegen.ON_DEMAND[n]() if n in codegen.ON_DEMAND else None for n in names}
    size = dict.fromkeys(names, 0)  # of the C file: the largest first, the last compile to start is short
    for name in names:  # stale sources and a wrong casadi, too, before the first compile
        art = describe(name, folder[name])
        art.check_dependencies()
        size[name] = len(sources(art, folder[name])[art.c_file])

    def one(name: str) -> Built:
        lib, seconds = build(name, folder[name])
        return Built(name, lib, seconds)

    done: dict[str, Built] = {}
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        futures = [pool.submit(one, n) for n in sorted(names, key=size.get, reverse=True)]
        try:
            for fut in as_completed(futures):
                b = fut.result()  # the first error (a compile error) propagates
                done[b.name] = b
                if report is not None:
                    report(b)
        except BaseException:  # do not start the queued compiles (the running ones finish)
            for fut in futures:
                fut.cancel()
            raise
    return [done[n] for n in names]
