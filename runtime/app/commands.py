"""Online ``opvc`` subcommands: ``simulate``, ``reproduce`` and ``tune``.

Every command checks what it can before any work: the scenario and its ``--set`` overrides, the
method parameters, that the simulation's dependencies import (dartpy) and that the output paths
(``--out``, ``--plot``) can be written; each problem is one line and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

from opvc_codegen.errors import DependencyError, OpvcError, OutputPathError, ParameterError, ScenarioError

from opvc_runtime.app import provenance

log = logging.getLogger("opvc")

#: The rows of ``opvc reproduce`` (Table II), in order.
REACHED_END = ("finished", "overran_end")
ROWS = ("pvc", "pvc_least_violation", "adaptive_min_k_gamma", "adaptive_paper_k_gamma", "opvc",
        "opvc_robust")
ROWS += ("conservative",)  # beyond the paper: the plan re-solved with τ/(1 + ε), tracked by PVC
ROWS += ("opvc_replan",)  # beyond the paper: opvc_robust with the TOPP re-solved on the learned model


def parse_rows(text: str, error: type[OpvcError] = ScenarioError) -> list[str]:
    """The labels of a ``--methods M1,M2,...`` list, each one of :data:`ROWS`, none twice; bad
    input raises ``error`` (one line: the CLI exits 2)."""
    labels = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in labels if m not in ROWS]
    if not labels or bad:
        raise error(f"--methods: unknown label {', '.join(bad) or repr(text)}; "
                    f"use a comma-separated list of {', '.join(ROWS)}")
    if len(set(labels)) != len(labels):
        raise error(f"--methods {text!r}: a label is listed twice")
    return labels


# Grid of `opvc tune` (w_low, w_high): the paper picked the pair with the shortest inversion-free T.
TUNE_W_LOW = (0.0, 10.0, 50.0, 100.0, 200.0)
TUNE_W_HIGH = (500.0, 1500.0, 5000.0, 15000.0)


class Progress:
    """Progress of a multi-run command on stderr: a tqdm bar on a terminal, one log line per
    event otherwise (a log file gets readable lines, not carriage returns)."""

    def __init__(self, total: int, enabled: bool = True) -> None:
        from tqdm import tqdm

        self.enabled = enabled
        self.total, self.done = total, 0
        self.tty = sys.stderr.isatty()
        self.bar = tqdm(total=total, file=sys.stderr, disable=not (enabled and self.tty),
                        dynamic_ncols=True, leave=True, bar_format="{l_bar}{bar}| {n}/{total} "
                        "[{elapsed}] {postfix}")

    def update(self, what: str, advance: bool = False) -> None:
        if advance:
            self.done += 1
            self.bar.update(1)
        if not self.enabled:
            return
        if self.tty:
            self.bar.set_postfix_str(what[:80])
        else:
            log.info("[%d/%d] %s", self.done, self.total, what)

    def close(self) -> None:
        self.bar.close()


def require_simulation() -> None:
    """Import what the closed loop needs (DART's dartpy), before any offline work: one line
    naming the fix instead of a traceback after the whole pipeline."""
    try:
        import dartpy  # noqa: F401
    except ImportError as exc:  # also a broken build: undefined symbol, missing libdart
        raise DependencyError(
            f"the simulation needs dartpy (DART's Python bindings), which does not import: {exc}; "
            "install it with `pip install dartpy` (or conda install -c conda-forge dartpy)") from None


def preflight(scenario) -> None:
    """Everything checkable in well under a second, before the offline pipeline: the
    simulation's imports and the tip path itself (zero length, vanishing speed)."""
    require_simulation()  # first: a missing dartpy is one line before the numerical imports
    from opvc_codegen.pipeline import build_path

    build_path(scenario)


def writable_dir(path: str | Path, flag: str = "--out") -> Path:
    """Create ``path`` (with parents) and check a file can be written in it, or raise one line."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        raise OutputPathError(f"{flag} {str(path)!r} cannot be written: {exc.strerror or exc}; "
                              "choose a writable directory") from None
    return p


def writable_file(path: str | Path, flag: str = "--plot") -> Path:
    """Check that ``path`` can be created (its directory is made), or raise one line."""
    p = Path(path)
    if p.exists() and p.is_dir():
        raise OutputPathError(f"{flag} {str(path)!r} is a directory; give a file name such as run.png")
    writable_dir(p.parent if str(p.parent) else ".", flag=f"{flag} {str(path)!r}: directory")
    return p


def load_with_overrides(scenario, sets: Sequence[str] | None = None):
    """The scenario (name, path or Scenario) with ``--set section.key=value`` overrides applied."""
    from opvc_codegen.scenario import Scenario, apply_overrides, load_scenario, parse_set

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return apply_overrides(sc, dict(parse_set(x) for x in sets or ()))


def _offline(scenario):
    """The offline pipeline of a :class:`~opvc_codegen.scenario.Scenario` (one OfflineResult,
    computed once per process: :func:`~opvc_codegen.pipeline.cached_offline`)."""
    from opvc_codegen.pipeline import cached_offline

    return cached_offline(scenario)


#: Command-line flags of ``opvc simulate`` that set a method parameter (same names as the fields).
PARAM_FLAGS = ("alpha", "k_gamma", "w_high", "w_low", "delta_s", "N", "inversion_policy")


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {k: getattr(args, k) for k in PARAM_FLAGS if getattr(args, k, None) is not None}


def method_params(scenario, method: str, overrides: dict[str, Any] | None = None):
    """The scenario's parameters of ``method`` with ``overrides`` (``dataclasses.replace``)."""
    from opvc_codegen.scenario import method_params as _method_params

    return _method_params(method, scenario.params(method), **(overrides or {}))


# --------------------------------------------------------------------------------------- simulate
def cmd_simulate(args: argparse.Namespace) -> int:
    sc = load_with_overrides(args.scenario, args.set)
    try:
        params = method_params(sc, args.method, _overrides(args))
    except ParameterError as exc:
        raise ParameterError(f"--method {args.method}: {exc}") from None
    if args.plot:
        writable_file(args.plot)
    preflight(sc)  # fail fast, before the offline pipeline runs (and before its imports)
    from opvc_runtime.app.figures import plot_run
    from opvc_runtime.simulation.simulate import simulate

    off = _offline(sc)
    plant = stable_plant(off, args.mass_scale, args.allow_unstable)  # unstable: one line, exit 2
    r = simulate(off, args.method, params, label=args.label or args.method, engine=args.engine,
                 plant=plant)
    row = r.metrics()
    if args.plot:
        plot_run(off, r, args.plot, w_low=getattr(r.params, "w_low", None),
                 w_high=getattr(r.params, "w_high", None))
        row["plot"] = str(args.plot)
    if args.json:
        json.dump(row, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print_rows([row])
    if r.message:
        print(r.message)
    return 0


def stable_plant(offline, mass_scale: float | None = None, allow_unstable: bool = False):
    """The run's plant (:func:`~opvc_runtime.simulation.simulate.make_plant`), after checking that the law's
    sampled feedback loop is stable on it at the start pose
    (:func:`~opvc_runtime.simulation.stability.require_stable_loop`: else one line naming the joint and the
    fix, :class:`~opvc_codegen.errors.UnstableLoopError`, before any simulation). With
    ``allow_unstable`` (``--allow-unstable``) that line is logged as a warning and the runs go
    ahead (to watch an unstable loop diverge)."""
    from opvc_codegen.errors import UnstableLoopError

    from opvc_runtime.simulation.simulate import make_plant
    from opvc_runtime.simulation.stability import require_stable_loop

    plant = make_plant(offline, mass_scale)
    try:
        require_stable_loop(offline, plant)
    except UnstableLoopError as exc:
        if not allow_unstable:
            raise
        log.warning("warning: %s (running anyway: --allow-unstable)", exc)
    return plant


def guarded_run(run, data, method: str, params, label: str):
    """``run()`` (a closed-loop run returning a SimResult), or ``rejected`` if the run's own plan
    cannot be made (:class:`~opvc_codegen.errors.ToppInfeasibleError`), or, if it raises a divergence
    anyway (:class:`~opvc_codegen.errors.SimulationError`, a singular or non-finite linear
    algebra), the ``diverged`` result naming it: one run never aborts a job of many."""
    import numpy as np

    from opvc_codegen.errors import SimulationError, ToppInfeasibleError

    from opvc_runtime.simulation.simulate import failed_result

    try:
        return run()
    except (SimulationError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return failed_result(data, method, params, label, "diverged", f"{type(exc).__name__}: {exc}")
    except ToppInfeasibleError as exc:  # a plan of its own that cannot be made (conservative)
        return failed_result(data, method, params, label, "rejected", str(exc))


def print_rows(rows) -> None:
    """The text table; metrics of a run that did not reach s = 1 are blanked (see table.row_flags)."""
    from opvc_runtime.app.table import row_flags, shown_metrics

    cols = [("RMSE mm", "rmse_mm", "8.3f"), ("e_max mm", "emax_mm", "9.3f"), ("T s", "T", "7.3f"),
            ("Δp_nom", "dp_nom", "7.1%"), ("Δp_true", "dp_true", "8.1%"), ("γ mean", "gamma_mean", "6.3f"),
            ("γ_f", "gamma_f", "6.3f"), ("inv", "bound_inversions", "5d"),
            ("sat", "saturated_steps", "5d"), ("end ṡ", "end_speed", "8.4f"),
            ("settle mm", "settle_emax_mm", "9.3f"), ("faults", "sensor_faults", "6d"),
            ("rate-lim", "rate_limited_steps", "8d"),
            ("wall s", "wall_time_s", "7.2f")]

    def width(fmt: str) -> int:
        return int("".join(ch for ch in fmt.split(".")[0] if ch.isdigit()))

    print(f"{'label':24s} {'status':15s} " + " ".join(f"{h:>{width(fmt)}s}" for h, _, fmt in cols)
          + "  flags")
    for r in rows:
        vals = shown_metrics(r)
        cells = [("-" if vals.get(k) is None else format(vals[k], fmt)).rjust(width(fmt))
                 for _, k, fmt in cols]
        print(f"{r['label']:24s} {r['status']:15s} " + " ".join(cells) + "  " + ", ".join(row_flags(r)))


# -------------------------------------------------------------------------------------- reproduce
def row_method(scenario, label: str) -> tuple[str, dict[str, Any]]:
    """The method and parameters of the ``opvc reproduce`` row ``label`` (one of :data:`ROWS`).

    For ``adaptive_min_k_gamma`` these are the adaptive parameters the k_γ search starts from
    (:func:`adaptive_min_k_gamma_row`). ``opvc sweep`` uses the same rows.
    """
    if label == "pvc":
        return "pvc", method_params(scenario, "pvc", {"inversion_policy": "saturate"})
    if label == "pvc_least_violation":
        return "pvc", method_params(scenario, "pvc", {"inversion_policy": "least_violation"})
    if label == "adaptive_min_k_gamma":
        return "adaptive", method_params(scenario, "adaptive")
    if label == "adaptive_paper_k_gamma":
        return "adaptive", method_params(scenario, "adaptive", {"k_gamma": scenario.k_gamma_paper})
    if label == "opvc":
        return "opvc", method_params(scenario, "opvc")
    if label == "opvc_robust":  # beyond the paper: [opvc_robust], the same defaults everywhere
        return "opvc_robust", method_params(scenario, "opvc_robust")
    if label == "conservative":  # beyond the paper: [conservative] (its PVC fields: [pvc]'s)
        return "conservative", method_params(scenario, "conservative")
    if label == "opvc_replan":  # beyond the paper: [opvc_replan]
        return "opvc_replan", method_params(scenario, "opvc_replan")
    raise ScenarioError(f"unknown row {label!r}; use one of {', '.join(ROWS)}")


def adaptive_min_k_gamma_row(data, scenario, plant=None, progress=None, candidates=None, engine="c"):
    """The row ``adaptive_min_k_gamma``: the run at the smallest inversion-free k_γ of (17)
    (:func:`~opvc_runtime.simulation.simulate.min_inversion_free_k_gamma`), or the largest candidate tried
    when none is; ``extra["k_gamma_search"]`` says which ("inversion-free" or
    "none inversion-free") and ``extra["k_gamma_tried"]`` lists [k_γ, inversions, status] of
    every run (both become keys of the row, :meth:`SimResult.metrics`)."""
    from opvc_runtime.simulation.simulate import min_inversion_free_k_gamma

    kw = {} if candidates is None else {"candidates": candidates}
    k_min, tried = min_inversion_free_k_gamma(
        data, params=row_method(scenario, "adaptive_min_k_gamma")[1], plant=plant, progress=progress,
        engine=engine, **kw)
    from opvc_runtime.app.table import K_GAMMA_NONE

    best = tried[-1][1]
    if k_min is None:
        best.message = (best.message + "; " if best.message else "") + \
            "no candidate k_γ was inversion-free; the largest one tried is shown"
    best.label = "adaptive_min_k_gamma"
    best.extra["k_gamma_search"] = "inversion-free" if k_min is not None else K_GAMMA_NONE
    best.extra["k_gamma_tried"] = [[k, r.bound_inversions, str(r.status)] for k, r in tried]
    return best


def _load_row_libraries(data, sc, plant) -> None:
    """Load every library the rows' compiled runs use (on a cold build cache: compile it, the
    work of ``opvc build``) before the closed-loop clock starts, so that ``wall_s["rows"]`` is
    the closed loop alone and the one-time build is reported apart (``wall_s["build"]``)."""
    from opvc_runtime.control.params import validate_params
    from opvc_runtime.control.step_engine import compiled_support
    from opvc_runtime.simulation.simulate import start_run

    for label in ROWS:
        method, params = row_method(sc, label)
        p = validate_params(method, params)
        if compiled_support(data, method, p) is None:
            start_run(data, method, p, plant, reference=False)


def reproduce(scenario="cylinder", out_dir: str | Path | None = None,
              progress: bool = True, figures: bool = True,
              sets: Sequence[str] | None = None, engine: str = "c",
              allow_unstable: bool = False) -> dict[str, Any]:
    """Run the paper's comparison (Table II rows) on ``scenario`` (name, path or Scenario, with
    ``--set`` overrides ``sets``); write results, table, figures to ``out_dir``.

    Returns {"offline": {...}, "rows": [row dicts], "results": [SimResult], "wall_s": {"rows":
    seconds of every closed-loop run after the offline step, "build": seconds loading (and on first
    use compiling) the libraries before them, "figures": ...}}; ``engine`` is
    :func:`~opvc_runtime.simulation.simulate.simulate`'s. An unstable law/plant pair is one line before any
    run (:func:`stable_plant`; ``allow_unstable``: a warning, and the rows run). No row aborts
    the job: a run that diverges anywhere (path, settle window, the k_γ search) is its row
    ``diverged`` with the message, and every other row is written.
    """
    import time

    sc = load_with_overrides(scenario, sets)
    out = writable_dir(out_dir) if out_dir is not None else None
    preflight(sc)  # fail fast, before the offline pipeline runs (and before its imports)
    from opvc_runtime.app.figures import MvcCurves, plot_run, plot_tip_paths
    from opvc_runtime.simulation.simulate import simulate
    from opvc_runtime.app.table import markdown_table, paper_table

    bar = Progress(total=len(ROWS) + 1, enabled=progress)
    bar.update("offline: IK, nominal and true TOPP")
    off = data = _offline(sc)
    bar.update(f"offline done: T_nom {off.T_nominal:.3f} s, T_true {off.T_true:.3f} s", advance=True)
    plant = stable_plant(data, allow_unstable=allow_unstable)  # else one line, before any run
    t_build = time.perf_counter()
    if engine == "c":
        _load_row_libraries(data, sc, plant)
    results = []
    t_rows = time.perf_counter()

    def run(label, method, params):
        bar.update(f"{label} …")
        r = guarded_run(lambda: simulate(data, method, params, label=label, plant=plant, engine=engine),
                        data, method, params, label)
        results.append(r)
        bar.update(f"{label}: {r.status}, T {r.T if r.T is None else round(r.T, 3)}", advance=True)
        return r

    run("pvc", *row_method(sc, "pvc"))
    run("pvc_least_violation", *row_method(sc, "pvc_least_violation"))
    bar.update("adaptive_min_k_gamma: raising k_γ until no bound inversion")
    best = guarded_run(lambda: adaptive_min_k_gamma_row(
        data, sc, plant,
        progress=lambda k, r: bar.update(f"adaptive k_γ={k:g}: {r.bound_inversions} inversions"),
        engine=engine), data, *row_method(sc, "adaptive_min_k_gamma"), "adaptive_min_k_gamma")
    results.append(best)
    bar.update(f"adaptive_min_k_gamma: k_γ = {best.params.k_gamma:g}"
               + (f" ({best.extra['k_gamma_search']})"), advance=True)
    run("adaptive_paper_k_gamma", *row_method(sc, "adaptive_paper_k_gamma"))
    run("opvc", *row_method(sc, "opvc"))
    run("opvc_robust", *row_method(sc, "opvc_robust"))
    run("conservative", *row_method(sc, "conservative"))
    run("opvc_replan", *row_method(sc, "opvc_replan"))

    wall = {"rows": time.perf_counter() - t_rows, "build": t_rows - t_build}
    rows = [r.metrics() for r in results]
    offline = {
        "scenario": sc.name, "T_nominal": off.T_nominal, "T_true": off.T_true,
        "mass_scale": sc.mass_scale, "critical_regions": [list(x) for x in off.critical_regions],
        "infeasible_regions": off.infeasible_regions,
        "critical_points": off.critical_points,
    }
    title, paper, columns = paper_table(sc)
    head = [{"label": "nominal", "T": off.T_nominal, "status": "-", "bound_inversions": "-"},
            {"label": "true", "T": off.T_true, "status": "-", "bound_inversions": "-"}]
    md = f"# {title}: {sc.name}\n\n" + markdown_table(head + rows, sc.name, paper, columns)
    if out is not None:
        (out / "results.json").write_text(json.dumps(rows, indent=2) + "\n")
        (out / "offline.json").write_text(json.dumps(offline, indent=2) + "\n")
        (out / "table.md").write_text(provenance.header() + md)
        if figures:
            t_fig = time.perf_counter()
            bar.update("figures")
            plotted = [r for r in results if r.t.size]  # a run with no samples has no curves
            plot_tip_paths(off, plotted, out / "fig2_tip_paths.png")
            curves = MvcCurves(off)
            for r in plotted:
                plot_run(off, r, out / f"fig3_{r.label}.png", curves,
                         w_low=getattr(r.params, "w_low", None), w_high=getattr(r.params, "w_high", None))
            wall["figures"] = time.perf_counter() - t_fig
    bar.close()
    return {"offline": offline, "rows": rows, "results": results, "table_md": md,
            "experiment": sc.law == "experiment", "wall_s": wall, "engine": engine}


def cmd_reproduce(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else Path("out") / Path(args.scenario).stem
    res = reproduce(args.scenario, out, progress=not args.quiet, sets=args.set, engine=args.engine,
                    allow_unstable=args.allow_unstable)
    off = res["offline"]
    print(f"scenario {off['scenario']}: T_nominal {off['T_nominal']:.3f} s, T_true {off['T_true']:.3f} s")
    print_rows(res["rows"])
    if res["experiment"]:  # the experiment's layout (Table III/IV) beside the paper's values
        print()
        print(res["table_md"], end="")
    w = res["wall_s"]
    print(f"closed loop: {len(res['results'])} rows in {w['rows']:.2f} s after the offline step "
          f"(engine {res['engine']}; libraries loaded before it in {w['build']:.2f} s, compiling any "
          "not yet built)" + (f", figures {w['figures']:.2f} s" if "figures" in w else ""))
    print(f"wrote {out / 'results.json'}, {out / 'table.md'} and figures in {out}/")
    return 0


# ------------------------------------------------------------------------------------------- tune
def tune(scenario, w_lows=TUNE_W_LOW, w_highs=TUNE_W_HIGH, progress: bool = True,
         sets: Sequence[str] | None = None):
    """Grid search of (w_low, w_high) for the shortest OPVC run without bound inversion (Sec. IV)
    that reaches s = 1 (``finished`` or ``overran_end``)."""
    from dataclasses import replace

    sc = load_with_overrides(scenario, sets)
    base = method_params(sc, "opvc")
    preflight(sc)  # fail fast, before the offline pipeline runs (and before its imports)
    from opvc_runtime.simulation.simulate import simulate

    off = data = _offline(sc)
    plant = stable_plant(data)
    grid = []
    bar = Progress(total=len(w_lows) * len(w_highs), enabled=progress)
    for wl in w_lows:
        for wh in w_highs:
            if wh < wl:
                bar.update(f"skip w_l={wl:g} > w_h={wh:g}", advance=True)
                continue
            p, lab = replace(base, w_low=wl, w_high=wh), f"opvc_wl{wl:g}_wh{wh:g}"
            r = guarded_run(lambda: simulate(data, "opvc", p, label=lab, plant=plant), data, "opvc", p, lab)
            grid.append({"w_low": wl, "w_high": wh, "status": str(r.status), "T": r.T,
                         "end_speed": r.end_speed,
                         "bound_inversions": r.bound_inversions, "emax_mm": r.emax_mm,
                         "gamma_mean": r.gamma_mean})
            bar.update(f"w_l={wl:g} w_h={wh:g}: T {r.T}, {r.bound_inversions} inv", advance=True)
    bar.close()
    ok = [g for g in grid if g["status"] in REACHED_END and g["bound_inversions"] == 0]
    best = min(ok, key=lambda g: g["T"]) if ok else None
    return {"scenario": off.scenario.name, "grid": grid, "best": best}


def cmd_tune(args: argparse.Namespace) -> int:
    w_lows = tuple(args.w_low) if args.w_low else TUNE_W_LOW
    w_highs = tuple(args.w_high) if args.w_high else TUNE_W_HIGH
    if any(w < 0 for w in (*w_lows, *w_highs)):
        raise ScenarioError("weights must be >= 0 (eq. 33)")
    res = tune(args.scenario, w_lows, w_highs, progress=not args.quiet, sets=args.set)
    if args.json:
        json.dump(res, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"{'w_low':>8s} {'w_high':>8s} {'status':15s} {'T s':>7s} {'inv':>4s} {'e_max mm':>9s} "
          f"{'γ mean':>6s}")
    for g in res["grid"]:
        T = "-" if g["T"] is None else f"{g['T']:.3f}"
        print(f"{g['w_low']:8g} {g['w_high']:8g} {g['status']:15s} {T:>7s} "
              f"{g['bound_inversions']:4d} {g['emax_mm']:9.3f} {g['gamma_mean']:6.3f}")
    b = res["best"]
    if b is None:
        print("no (w_low, w_high) on the grid was inversion-free")
        return 1
    print(f"best: w_low = {b['w_low']:g}, w_high = {b['w_high']:g} (T = {b['T']:.3f} s, no bound inversion)")
    return 0


# ------------------------------------------------------------------------------------- registration
ENGINE_HELP = ("c: the compiled 1 kHz step (generated C, default); python: the Python reference "
               "implementation (same results to rounding, about 5-8x slower)")


UNSTABLE_HELP = ("run even if the law's sampled feedback loop is unstable on the plant at the start "
                 "pose (the check's line becomes a warning; the runs diverge)")


def add_online_commands(sub) -> None:
    from opvc_codegen.scenario import INVERSION_POLICIES, METHODS

    set_help = ("override a scenario key, validated like the TOML (repeatable), "
                "e.g. --set critical.eps=0.05")
    sm = sub.add_parser("simulate", help="one closed-loop DART simulation")
    sm.add_argument("scenario")
    sm.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=set_help)
    sm.add_argument("--method", required=True, choices=METHODS)
    sm.add_argument("--alpha", type=float, help="α of eq. (13)")
    sm.add_argument("--k-gamma", dest="k_gamma", type=float, help="k_γ of (17) or of OPVC's filter")
    sm.add_argument("--w-high", dest="w_high", type=float, help="w_high of eq. (33)")
    sm.add_argument("--w-low", dest="w_low", type=float, help="w_low of eq. (33)")
    sm.add_argument("--delta-s", dest="delta_s", type=float, help="horizon Δs (fraction of s)")
    sm.add_argument("--N", type=int, help="horizon points")
    sm.add_argument("--inversion-policy", dest="inversion_policy", choices=INVERSION_POLICIES)
    sm.add_argument("--mass-scale", dest="mass_scale", type=float, help="true-model mass factor")
    sm.add_argument("--label")
    sm.add_argument("--json", action="store_true")
    sm.add_argument("--plot", metavar="FILE.png")
    sm.add_argument("--engine", choices=("c", "python"), default="c", help=ENGINE_HELP)
    sm.add_argument("--allow-unstable", dest="allow_unstable", action="store_true", help=UNSTABLE_HELP)
    sm.set_defaults(func=cmd_simulate)

    rp = sub.add_parser("reproduce", help="the paper's Table II rows and Figs. 2-3")
    rp.add_argument("scenario", nargs="?", default="cylinder")
    rp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=set_help)
    rp.add_argument("--out", help="output directory (default out/SCENARIO)")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.add_argument("--engine", choices=("c", "python"), default="c", help=ENGINE_HELP)
    rp.add_argument("--allow-unstable", dest="allow_unstable", action="store_true", help=UNSTABLE_HELP)
    rp.set_defaults(func=cmd_reproduce)

    tn = sub.add_parser("tune", help="search (w_low, w_high) for the shortest inversion-free OPVC run")
    tn.add_argument("scenario")
    tn.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=set_help)
    tn.add_argument("--w-low", dest="w_low", type=float, nargs="+")
    tn.add_argument("--w-high", dest="w_high", type=float, nargs="+")
    tn.add_argument("--json", action="store_true")
    tn.add_argument("--quiet", action="store_true")
    tn.set_defaults(func=cmd_tune)
