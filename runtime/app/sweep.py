"""``opvc sweep``: a robustness study, the rows of ``opvc reproduce`` over scenario keys × seeds.

One *cell* is one combination of the ``--vary`` values (the scenario with those keys overridden,
validated like its TOML); one *run* is (cell, method label, seed i), with ``sensors.seed = i``,
i = 0…N−1 (when the scenario schema knows ``sensors.seed``; ``true_model.link_seed`` stays the
scenario's unless varied). The method labels are the rows of ``opvc reproduce``
(:data:`opvc_runtime.app.commands.ROWS`, :func:`~opvc_runtime.app.commands.row_method`);
``adaptive_min_k_gamma`` is searched once per cell on seed 0
(:func:`~opvc_runtime.app.commands.adaptive_min_k_gamma_row`, exactly reproduce's row) and that k_γ of
(17) is held fixed for the other seeds.

Offline cases. The offline pipeline (IK, nominal and true TOPP (23)-(27), critical regions) depends
only on the keys that are not in :data:`~opvc_codegen.pipeline.ONLINE_SECTIONS` /
:data:`~opvc_codegen.pipeline.ONLINE_KEYS`; it runs once per distinct offline case, in the parent,
before any run (varying noise, friction or controller keys reuses it). The :class:`~opvc_codegen.pipeline.OfflineResult` holds CasADi SX expressions (p(s)),
which pickle only inside ``casadi.global_pickle_context``: the parent pickles each case once and
ships the bytes once per worker process (process-pool initializer; Dask: ``scatter(broadcast=True)``),
where they are unpickled once and cached. Measured on the built-in cylinder (K = 1000, 2001 IK
nodes; 2 busy cores): the pipeline takes 2.3-4.3 s, pickling 0.02 s (6.8 MB), unpickling 0.012 s;
so shipping beats letting every worker rebuild the case by two orders of magnitude per worker. Each run
then builds its :class:`~opvc_runtime.simulation.simulate.OfflineData` from the cached result and the run's own
scenario, so the online settings (controller law, noise, seed …) are the run's.

Runs go to a local process pool (workers forked from a fork server that has done the imports,
:func:`pool_context`) or, with ``--scheduler``, to a Dask distributed cluster; the rows are the same
either way and in a fixed order (cell, method, seed), so the same arguments give the same numbers
(wall times aside). No run aborts the sweep: a run that diverges (on the path, in the settle
window, in the k_γ search) is a row ``diverged`` with its message; a cell whose law is unstable
on its plant (:mod:`opvc_runtime.simulation.stability`) has rows ``rejected`` with that line; any other
exception is a row ``error``; a run that does not finish is a row with its status.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import itertools
import json
import multiprocessing
import os
import pickle
import socket
import threading
import time
from pathlib import Path
from typing import Any, Sequence

from opvc_codegen.errors import OpvcError, ScenarioError

from opvc_runtime.app import provenance
from opvc_runtime.app.commands import ROWS, Progress, parse_rows, require_simulation, writable_dir
from opvc_runtime.app.sweep_report import (cell_name, fill_keys, format_summary, format_summary_markdown,
                                          plot_sweep, summarize, toml_text, write_csv)

#: The label whose k_γ is searched once per cell (seed 0) and then held fixed.
SEARCH_LABEL = "adaptive_min_k_gamma"
#: Seconds to wait for a Dask scheduler before giving up.
SCHEDULER_TIMEOUT_S = 3.0


class SweepError(OpvcError):
    """Bad ``opvc sweep`` input (``--vary``, ``--seeds``, ``--methods``, ``--out``, ``--scheduler``)."""


# ------------------------------------------------------------------------------------- arguments
def split_values(text: str) -> list[str]:
    """``"0,1e-3,[1, 2]"`` -> ``["0", "1e-3", "[1, 2]"]``: commas inside brackets or quotes stay."""
    out, cur, depth, quote = [], [], 0, None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_vary(text: str) -> tuple[str, list[Any]]:
    """``"section.key=V1,V2"`` -> ``("section.key", [V1, V2])``, each value read like ``--set``."""
    from opvc_codegen.scenario import parse_set

    key, sep, raw = text.partition("=")
    key = key.strip()
    parts = split_values(raw) if sep else []
    if not sep or not key or not parts or any(not p for p in parts):
        raise SweepError(f"--vary {text!r}: expected section.key=V1,V2,..., "
                         "e.g. --vary sensors.dq_noise_std=0,0.001")
    try:
        values = [parse_set(f"{key}={p}")[1] for p in parts]
    except ScenarioError as exc:
        raise SweepError(f"--vary {text!r}: {_plain(exc)}") from None
    if len({json.dumps(v) for v in values}) != len(values):
        raise SweepError(f"--vary {text!r}: a value is listed twice")
    return key, values


def _plain(exc: Exception) -> str:
    """A scenario validation message without the ``--set`` wording of :func:`apply_overrides`."""
    return str(exc).replace("--set: ", "").replace(" (with --set)", "")


def parse_methods(text: str) -> list[str]:
    """``--methods`` of ``opvc sweep`` (:func:`~opvc_runtime.app.commands.parse_rows`)."""
    return parse_rows(text, SweepError)


def _positive_int(flag: str, text: Any) -> int:
    try:
        n = int(str(text))
    except ValueError:
        n = 0
    if n < 1:
        raise SweepError(f"{flag} must be a whole number >= 1, got {text!r}")
    return n


def connect_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``address``, or a :class:`SweepError` within
    about ``timeout`` seconds."""
    try:
        from distributed import Client
    except ImportError:
        raise SweepError("--scheduler needs the 'distributed' package: pip install 'opvc[cluster]'") from None
    from distributed.comm import get_address_host_port

    def fail(reason: str) -> SweepError:
        return SweepError(f"--scheduler {address!r}: no Dask scheduler reachable within {timeout:g} s "
                          f"({reason[:120]}); start one with `dask scheduler` or drop --scheduler")

    scheme = address.partition("://")[0] if "://" in address else "tcp"
    try:  # a plain TCP probe first: a refused or malformed address fails at once, not after retries
        if scheme == "tcp":
            host, port = get_address_host_port(address)
            socket.create_connection((host, port), timeout=timeout).close()
    except ValueError as exc:
        raise SweepError(f"--scheduler {address!r}: not an address ({exc}); use tcp://HOST:PORT") from None
    except OSError as exc:
        raise fail(str(exc) or type(exc).__name__) from None
    try:
        return Client(address, timeout=f"{timeout}s", set_as_default=False)
    except Exception as exc:  # something listens there, but it is not a scheduler
        raise fail("it answers, but not as a Dask scheduler: " +
                   (str(exc).splitlines()[0] if str(exc) else type(exc).__name__)) from None


# ----------------------------------------------------------------------------------- sweep plan
@dataclasses.dataclass
class Cell:
    values: dict[str, Any]      # the varied keys' values, in --vary order
    scenario: Any               # the base scenario with them applied
    case: int                   # index of its offline case


def offline_key(scenario) -> str:
    """The part of ``scenario`` the offline pipeline depends on, as canonical JSON (equal keys,
    equal :func:`~opvc_codegen.pipeline.run_offline` results)."""
    import tomllib

    from opvc_codegen.pipeline import ONLINE_KEYS, ONLINE_SECTIONS  # what run_offline never reads

    data = tomllib.loads(scenario.source) if scenario.source else {}
    kept = {}
    for section, body in sorted(data.items()):
        if section in ONLINE_SECTIONS:
            continue
        body = {k: v for k, v in sorted(body.items()) if f"{section}.{k}" not in ONLINE_KEYS}
        if body:  # an emptied section is an absent one
            kept[section] = body
    if "path" not in kept:  # a Scenario built in code: its path spec stands for [path]
        kept["path"] = dataclasses.asdict(scenario.path)
    return json.dumps(kept, sort_keys=True)


def _seed_supported(scenario) -> bool:
    """Whether the scenario schema knows ``sensors.seed`` (the [sensors] section)."""
    from opvc_codegen.scenario import apply_overrides

    try:
        apply_overrides(scenario, {"sensors.seed": 0})
    except ScenarioError:
        return False
    return True


def plan_cells(base, vary: Sequence[tuple[str, list[Any]]]) -> list[Cell]:
    """Every combination of the ``--vary`` values, validated; offline cases numbered in order."""
    from opvc_codegen.scenario import apply_overrides

    keys = [k for k, _ in vary]
    if len(set(keys)) != len(keys):
        raise SweepError("--vary: a key is given twice; list all its values in one --vary")
    if "sensors.seed" in keys:
        raise SweepError("--vary sensors.seed: the seed is set per run by --seeds (run i uses seed i)")
    for key, values in vary:  # each value alone first, so that the message names it
        for v in values:
            try:
                apply_overrides(base, {key: v})
            except ScenarioError as exc:
                raise SweepError(f"--vary {key}={toml_text(v)}: {_plain(exc)}") from None
    cells: list[Cell] = []
    cases: dict[str, int] = {}
    for combo in itertools.product(*[values for _, values in vary]):
        values = dict(zip(keys, combo))
        try:
            sc = apply_overrides(base, values)
        except ScenarioError as exc:
            raise SweepError(f"--vary cell {cell_name(values)}: {_plain(exc)}") from None
        case = cases.setdefault(offline_key(sc), len(cases))
        cells.append(Cell(values, sc, case))
    return cells


# --------------------------------------------------------------------- offline cases and workers
# Per process: offline bytes shipped to it, the unpickled results, and (per thread) DART plants.
_BLOBS: dict[str, bytes] = {}
_CASES: dict[str, Any] = {}
_LOCAL = threading.local()
_LOCK = threading.Lock()


def compute_case(scenario) -> tuple[bytes, dict[str, Any]]:
    """Run the offline pipeline of ``scenario`` once and pickle it for the workers (through the
    product's per-process cache: cases posing the same TOPP problem, e.g. a payload error on one
    nominal model, solve it once; the deterministic solve makes the rows bit-identical)."""
    import casadi

    from opvc_codegen.pipeline import cached_offline

    t0 = time.perf_counter()
    off = cached_offline(scenario)
    seconds = time.perf_counter() - t0
    with casadi.global_pickle_context():  # p(s) is a CasADi SX expression
        blob = pickle.dumps(off, protocol=pickle.HIGHEST_PROTOCOL)
    info = {"T_nominal": float(off.T_nominal), "T_true": float(off.T_true), "offline_s": seconds,
            "pickle_bytes": len(blob)}
    return blob, info


def _install_blobs(blobs: dict[str, bytes], environ: dict[str, str], cwd: str) -> None:
    """Process-pool initializer: the offline cases, pickled once per worker; and the parent's
    environment and working directory as the pool starts (a fork server keeps those of its own
    start, a spawned worker would have the parent's)."""
    os.environ.clear()
    os.environ.update(environ)
    os.chdir(cwd)
    _BLOBS.update(blobs)


def _offline_result(key: str, blob: bytes | None):
    import casadi

    with _LOCK:
        off = _CASES.get(key)
        if off is None:
            with casadi.global_unpickle_context():
                off = pickle.loads(blob if blob is not None else _BLOBS[key])
            _CASES[key] = off
    return off


def _plant(data, run_key: str):
    """A DART plant for this thread, rebuilt when the run's scenario differs from the last one
    (``simulate`` resets a reused plant, as ``opvc reproduce`` relies on)."""
    from opvc_runtime.simulation.simulate import make_plant

    if getattr(_LOCAL, "key", None) != run_key:
        _LOCAL.plant, _LOCAL.key = make_plant(data), run_key
    return _LOCAL.plant


def _simulate_row(off, scenario, label: str, k_gamma: float | None,
                  allow_unstable: bool = False) -> tuple[dict[str, Any], float | None]:
    """The one place that calls the online side: (results.json row, k_γ found by the search)."""
    from opvc_runtime.app.commands import adaptive_min_k_gamma_row, row_method
    from opvc_runtime.simulation.simulate import simulate

    from opvc_runtime.simulation.stability import require_stable_loop

    run_off = dataclasses.replace(off, scenario=scenario)  # the run's online settings
    plant = _plant(run_off, scenario.source)
    if not allow_unstable:
        require_stable_loop(run_off, plant)  # UnstableLoopError: the cell's rows are ``rejected``
    if label == SEARCH_LABEL and k_gamma is None:
        r = adaptive_min_k_gamma_row(run_off, scenario, plant)  # its row has k_gamma_tried
        return r.metrics(), float(r.params.k_gamma)
    method, params = row_method(scenario, label)
    if k_gamma is not None:
        params = dataclasses.replace(params, k_gamma=k_gamma)
    row = simulate(run_off, method, params, label=label, plant=plant).metrics()
    if label == SEARCH_LABEL:
        row["k_gamma_search"] = "held fixed from seed 0"
    return row, k_gamma


def run_task(task: dict[str, Any], blob: bytes | None = None) -> dict[str, Any]:
    """One run (or the seed-0 k_γ search) on a worker; never raises: errors become the row
    (``rejected``: the law's loop is unstable on the cell's plant, or the run's own plan cannot be
    made (``conservative``), not run; ``diverged``: a
    divergence that escaped the run itself; ``error``: anything else)."""
    import numpy as np

    from opvc_codegen.errors import SimulationError, ToppInfeasibleError, UnstableLoopError

    try:
        off = _offline_result(task["case_key"], blob)
        row, k = _simulate_row(off, task["scenario"], task["label"], task["k_gamma"],
                               task.get("allow_unstable", False))
        return {"row": row, "k_gamma": k}
    except (UnstableLoopError, ToppInfeasibleError) as exc:  # the loop or the run's own plan
        return {"row": _error_row(task["label"], str(exc), "rejected"), "k_gamma": None}
    except (SimulationError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return {"row": _error_row(task["label"], f"{type(exc).__name__}: {exc}", "diverged"),
                "k_gamma": None}
    except Exception as exc:  # a failed run is a row, not a crashed sweep
        return {"row": _error_row(task["label"], f"{type(exc).__name__}: {exc}"), "k_gamma": None}


def _error_row(label: str, message: str, status: str = "error") -> dict[str, Any]:
    return {"label": label, "status": status, "message": message}


#: What every local-pool worker imports for its runs (the offline result's classes, the online
#: side): imported once, in the fork server, instead of once per spawned worker.
WORKER_MODULES = ("opvc_codegen.pipeline", "opvc_runtime.simulation.simulate", "opvc_runtime.app.commands",
                  "opvc_runtime.simulation.plant", "opvc_runtime.control.step_engine", "opvc_runtime.app.sweep")


def pool_context():
    """The local pool's start method: a fork server that has imported :data:`WORKER_MODULES`
    and nothing else (no solver, plant or CasADi function made), forked per worker; so a worker
    starts with the imports done, and the parent, which may hold IPOPT/CasADi state, is never
    forked. Where there is no fork server (Windows): spawned workers."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(WORKER_MODULES))  # (no effect once this process's server runs)
    return ctx


class LocalPool:
    """Worker processes from :func:`pool_context` (never a fork of the parent)."""

    def __init__(self, workers: int, blobs: dict[str, bytes]) -> None:
        self.ex = cf.ProcessPoolExecutor(workers, mp_context=pool_context(),
                                         initializer=_install_blobs,
                                         initargs=(blobs, dict(os.environ), os.getcwd()))

    def submit(self, task):
        return self.ex.submit(run_task, task)

    def wait(self, futures):
        return cf.wait(futures, return_when=cf.FIRST_COMPLETED).done

    def close(self) -> None:
        self.ex.shutdown(cancel_futures=True)


class _DaskPool:
    def __init__(self, client, blobs: dict[str, bytes]) -> None:
        self.client = client
        self.refs = {k: client.scatter(b, broadcast=True, hash=False) for k, b in blobs.items()}

    def submit(self, task):
        return self.client.submit(run_task, task, self.refs[task["case_key"]], pure=False)

    def wait(self, futures):
        from distributed import wait

        with self.client.as_current():  # the client is not made the process-wide default
            return wait(futures, return_when="FIRST_COMPLETED").done

    def close(self) -> None:
        self.client.close()


# ------------------------------------------------------------------------------------------ sweep
def sweep(
    scenario: str,
    vary: Sequence[tuple[str, list[Any]]],
    seeds: int,
    methods: Sequence[str],
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    sets: dict[str, Any] | None = None,
    progress: bool = True,
    figures: bool = True,
    allow_unstable: bool = False,
) -> dict[str, Any]:
    """Run the study; write ``sweep.json``, ``sweep.csv``, ``summary.txt`` and figures to ``out_dir``.

    Returns the ``sweep.json`` object: ``runs`` (one row per run: ``label``, ``seed``, the varied
    keys, every results.json key), ``offline_cases`` (one entry per offline pipeline run),
    ``summary`` (per cell and label) and the arguments. All input is checked before any work.
    """
    from opvc_codegen.scenario import apply_overrides, load_scenario

    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise SweepError(f"--seeds must be a whole number >= 1, got {seeds!r}")
    methods = parse_methods(",".join(methods))
    workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"--workers must be a whole number >= 1, got {workers!r}")
    sets = dict(sets or {})
    if "sensors.seed" in sets:
        raise SweepError("--set sensors.seed: the seed is set per run by --seeds (run i uses seed i)")
    base = apply_overrides(load_scenario(scenario), sets)
    cells = plan_cells(base, vary)
    seeded = _seed_supported(base)
    out = writable_dir(out_dir, "--out")
    require_simulation()
    client = connect_scheduler(scheduler) if scheduler else None

    # ---- the offline pipeline, once per distinct offline case (in the parent)
    keys = {c.case: offline_key(c.scenario) for c in cells}
    first = {c.case: c for c in reversed(cells)}
    blobs: dict[str, bytes] = {}
    case_info: list[dict[str, Any]] = []
    failed: dict[int, str] = {}
    bar = Progress(len(cells) * len(methods) * seeds, enabled=progress)
    for case in sorted(keys):
        bar.update(f"offline case {case + 1}/{len(keys)}: IK and TOPP ({cell_name(first[case].values)})")
        try:
            blob, info = compute_case(first[case].scenario)
        except OpvcError as exc:
            failed[case] = f"{type(exc).__name__}: {exc}"
            case_info.append({"case": case, "cell": first[case].values, "error": str(exc)})
            continue
        blobs[keys[case]] = blob
        case_info.append({"case": case, "cell": first[case].values, **info})
    if failed and len(failed) == len(keys):
        bar.close()
        if client is not None:
            client.close()
        raise SweepError(f"the offline pipeline failed for every cell: {next(iter(failed.values()))}")

    # ---- runs: index = (cell, method, seed) so the rows come out in a fixed order
    def task(ci: int, mi: int, seed: int, k_gamma: float | None = None) -> dict[str, Any]:
        cell = cells[ci]
        sc = apply_overrides(cell.scenario, {"sensors.seed": seed}) if seeded else cell.scenario
        return {"index": (ci * len(methods) + mi) * seeds + seed, "cell": ci, "method": mi,
                "seed": seed, "label": methods[mi], "scenario": sc, "case_key": keys[cell.case],
                "k_gamma": k_gamma, "allow_unstable": allow_unstable}

    rows: list[dict[str, Any] | None] = [None] * (len(cells) * len(methods) * seeds)
    todo: list[dict[str, Any]] = []
    for ci, cell in enumerate(cells):
        for mi, label in enumerate(methods):
            for seed in range(seeds if label != SEARCH_LABEL else 1):  # search first: the longest
                t = task(ci, mi, seed)
                if cell.case in failed:
                    rows[t["index"]] = _error_row(label, f"offline pipeline failed: {failed[cell.case]}")
                else:
                    todo.append(t)
    todo.sort(key=lambda t: t["label"] != SEARCH_LABEL)
    for ci, cell in enumerate(cells):  # the fixed-k_γ seeds of a failed case
        if cell.case in failed and SEARCH_LABEL in methods:
            for seed in range(1, seeds):
                t = task(ci, methods.index(SEARCH_LABEL), seed)
                rows[t["index"]] = _error_row(SEARCH_LABEL, f"offline pipeline failed: {failed[cell.case]}")
    for _ in range(sum(r is not None for r in rows)):
        bar.update("offline pipeline failed", advance=True)

    t0 = time.perf_counter()
    pool = _DaskPool(client, blobs) if client is not None else \
        LocalPool(min(workers, max(len(todo), 1)), blobs)
    try:
        pending = {pool.submit(t): t for t in todo}
        while pending:
            for fut in pool.wait(list(pending)):
                t = pending.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # the worker died (e.g. a crash in native code)
                    res = {"row": _error_row(t["label"], f"worker failed: {type(exc).__name__}: {exc}"),
                           "k_gamma": None}
                rows[t["index"]] = res["row"]
                bar.update(f"{cell_name(cells[t['cell']].values)} {t['label']} seed {t['seed']}: "
                           f"{res['row'].get('status')}", advance=True)
                if t["label"] == SEARCH_LABEL and t["k_gamma"] is None:
                    for seed in range(1, seeds):
                        if res["k_gamma"] is None and res["row"]["status"] == "rejected":
                            rows[t["index"] + seed] = _error_row(SEARCH_LABEL, res["row"]["message"],
                                                                 "rejected")
                            bar.update(f"{SEARCH_LABEL} seed {seed}: rejected", advance=True)
                        elif res["k_gamma"] is None:
                            rows[t["index"] + seed] = _error_row(
                                SEARCH_LABEL, f"the seed-0 k_γ search failed: {res['row']['message']}")
                            bar.update(f"{SEARCH_LABEL} seed {seed}: no k_γ", advance=True)
                        else:
                            nt = task(t["cell"], t["method"], seed, res["k_gamma"])
                            pending[pool.submit(nt)] = nt
    finally:
        pool.close()
        bar.close()
    wall = time.perf_counter() - t0

    runs = []
    for ci, cell in enumerate(cells):
        for mi, label in enumerate(methods):
            for seed in range(seeds):
                row = rows[(ci * len(methods) + mi) * seeds + seed]
                runs.append({"label": label, "seed": seed, **cell.values,
                             **{k: v for k, v in row.items() if k != "label"}})
    fill_keys(runs)
    result = {
        "scenario": base.name,
        "vary": {k: v for k, v in vary},
        "set": sets,
        "seeds": seeds,
        "seed_key": "sensors.seed" if seeded else None,
        "methods": list(methods),
        "backend": f"dask {scheduler}" if scheduler else f"process pool, {pool_workers(workers, todo)} workers",
        "offline_cases": case_info,
        "runs": runs,
        "summary": summarize(runs, [c.values for c in cells], methods),
        "wall_time_s": wall,
    }
    (out / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
    write_csv(runs, out / "sweep.csv")
    text = format_summary(result["summary"])
    (out / "summary.txt").write_text(text + "\n")
    (out / "summary.md").write_text(provenance.header() + format_summary_markdown(result["summary"]))
    if figures:
        result["figures"] = [str(p) for p in plot_sweep(result, out)]
    return result


def pool_workers(workers: int, todo: Sequence) -> int:
    return min(workers, max(len(todo), 1))


# -------------------------------------------------------------------------------------------- CLI
def cmd_sweep(args: argparse.Namespace) -> int:
    from opvc_codegen.scenario import parse_set

    vary = [parse_vary(v) for v in args.vary]
    sets = dict(parse_set(s) for s in (args.set or []))
    res = sweep(args.scenario, vary, _positive_int("--seeds", args.seeds), parse_methods(args.methods),
                args.out, workers=None if args.workers is None else _positive_int("--workers", args.workers),
                scheduler=args.scheduler, sets=sets, progress=not args.quiet,
                allow_unstable=args.allow_unstable)
    print(format_summary(res["summary"]))
    n_off = len(res["offline_cases"])
    print(f"{len(res['runs'])} runs on {res['backend']}, {n_off} offline case{'s' * (n_off != 1)}, "
          f"{res['wall_time_s']:.1f} s; wrote {Path(args.out) / 'sweep.json'}, sweep.csv, summary.txt"
          + (", " + ", ".join(Path(p).name for p in res.get("figures", [])) if res.get("figures") else ""))
    return 0


def add_sweep_command(sub) -> None:
    """Register ``opvc sweep`` on the ``opvc`` subparsers."""
    sw = sub.add_parser("sweep", help="robustness study: reproduce rows over scenario keys × seeds")
    sw.add_argument("scenario", help="built-in name or path to a .toml file")
    sw.add_argument("--vary", action="append", required=True, metavar="KEY=V1,V2,...",
                    help="a scenario key section.key and its values (repeat for a grid)")
    sw.add_argument("--seeds", required=True, metavar="N", help="runs per cell, sensors.seed = 0..N-1")
    sw.add_argument("--methods", required=True, metavar="M1,M2,...", help=f"labels of {', '.join(ROWS)}")
    sw.add_argument("--workers", metavar="K", help="local worker processes (default: the CPU count)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (tcp://host:port)")
    sw.add_argument("--set", action="append", metavar="section.key=value",
                    help="override a scenario key for every run")
    sw.add_argument("--out", required=True, metavar="DIR", help="output directory")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.add_argument("--allow-unstable", dest="allow_unstable", action="store_true",
                    help="run the cells whose law is unstable on their plant instead of rejecting "
                         "them (their runs diverge)")
    sw.set_defaults(func=cmd_sweep)
