"""``opvc circles``: methods side by side on seeded random vertical circles (beyond the paper).

The circles are :func:`opvc_codegen.random_circles.random_vertical_circles` (its docstring states
the distribution). Every draw is a row, in draw order: a circle the IK cannot follow is
``unreachable``; one whose true robot has no feasible profile (23)-(27) has T_true
``infeasible`` and its methods still run, planned on the nominal model, on the true plant (no
Δp_true); a run that diverges or is rejected is that run's status. The metrics are
:meth:`~opvc_runtime.simulation.metrics.SimResult.metrics`, blanked and formatted by
:mod:`opvc_runtime.app.table` as in ``opvc reproduce``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from opvc_codegen.errors import ScenarioError

from opvc_runtime.app import provenance
from opvc_runtime.app.commands import ROWS, Progress, parse_rows

DEFAULT_METHODS = ("opvc", "opvc_robust", "opvc_replan")
MAX_CIRCLES = 1000


def _run(off, sc, label: str, plant, engine: str) -> dict[str, Any]:
    """One method's results.json row; a divergence or an unexpected error is the row's status."""
    from opvc_runtime.app.commands import adaptive_min_k_gamma_row, guarded_run, row_method
    from opvc_runtime.simulation.simulate import failed_result, simulate

    method, params = row_method(sc, label)
    if label == "adaptive_min_k_gamma":
        go = lambda: adaptive_min_k_gamma_row(off, sc, plant, engine=engine)  # noqa: E731
    else:
        go = lambda: simulate(off, method, params, label=label, plant=plant, engine=engine)  # noqa: E731
    try:
        return guarded_run(go, off, method, params, label).metrics()
    except Exception as exc:  # one run never loses the study (as in `opvc sweep`)
        return failed_result(off, method, params, label, "error", f"{type(exc).__name__}: {exc}").metrics()


def circle_row(circle, labels: Sequence[str], engine: str = "c", progress=None) -> dict[str, Any]:
    """The row of one circle: its geometry, T_nominal, T_true (None if no true-model profile
    exists: ``true_feasible`` False), ``offline`` (``ok``, ``unreachable``, ``no_plan``: not even
    the nominal profile exists; then ``message``) and ``runs`` (one results.json row per label)."""
    from opvc_codegen.errors import ToppInfeasibleError, UnreachablePathError, UnstableLoopError
    from opvc_codegen.pipeline import cached_offline
    from opvc_codegen.scenario import apply_overrides

    from opvc_runtime.app.commands import row_method, stable_plant
    from opvc_runtime.simulation.simulate import failed_result

    sc = circle.scenario()
    row: dict[str, Any] = {"circle": circle.name, "centre_m": list(circle.centre), "radius_m": circle.r,
                           "plane_angle_deg": circle.psi_deg, "offline": "ok", "message": "",
                           "T_nominal": None, "T_true": None, "true_feasible": None, "runs": []}
    try:
        off = cached_offline(sc)
        row["true_feasible"] = True
    except UnreachablePathError as exc:
        return {**row, "offline": "unreachable", "message": str(exc)}
    except ToppInfeasibleError as exc:
        try:  # plan on the nominal model alone (true model = nominal); the plant stays the true one
            off = cached_offline(apply_overrides(sc, {"true_model.mass_scale": 1.0}))
        except ToppInfeasibleError as exc2:
            return {**row, "offline": "no_plan", "message": str(exc2)}
        row.update(true_feasible=False, message=f"no true-model profile: {exc}")
    row["T_nominal"] = off.T_nominal
    row["T_true"] = off.T_true if row["true_feasible"] else None
    plant, rejected = None, ""
    try:
        plant = stable_plant(off, sc.mass_scale)
    except UnstableLoopError as exc:  # every run of this circle is rejected, named
        rejected = str(exc)
    for label in labels:
        if progress:
            progress(f"{circle.name} {label} …")
        if plant is None:
            run = failed_result(off, *row_method(sc, label), label, "rejected", rejected).metrics()
        else:
            run = _run(off, sc, label, plant, engine)
        if not row["true_feasible"]:  # its T_true is the nominal model's: no Δp_true
            run.update(T_true=None, dp_true=None)
        row["runs"].append(run)
    return row


def circles_study(n: int = 10, seed: int = 0, labels: Sequence[str] = DEFAULT_METHODS,
                  out_dir: str | Path | None = None, progress: bool = True,
                  engine: str = "c") -> dict[str, Any]:
    """Every circle of ``random_vertical_circles(n, seed)`` with the methods ``labels`` (their
    defaults); writes ``results.json`` (after each circle) and ``table.md`` into ``out_dir``."""
    from opvc_codegen import random_circles as rc

    from opvc_runtime.app.commands import preflight, writable_dir

    if not 1 <= n <= MAX_CIRCLES:
        raise ScenarioError(f"--n must be a whole number in [1, {MAX_CIRCLES}], got {n!r}")
    if seed < 0:
        raise ScenarioError(f"--seed must be a whole number >= 0, got {seed!r}")
    labels = list(labels)
    out = writable_dir(out_dir) if out_dir is not None else None
    circles = rc.random_vertical_circles(n, seed)
    preflight(circles[0].scenario())  # dartpy imports, before any offline work
    res: dict[str, Any] = {"n": n, "seed": seed, "methods": labels, "engine": engine,
                           "distribution": rc.DISTRIBUTION, "circles": []}
    bar = Progress(total=n, enabled=progress)
    for c in circles:
        res["circles"].append(circle_row(c, labels, engine, progress=bar.update))
        bar.update(f"{c.name} done", advance=True)
        if out is not None:
            (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    bar.close()
    res["table_md"] = markdown(res)
    if out is not None:
        (out / "table.md").write_text(provenance.header() + res["table_md"])
    return res


# ------------------------------------------------------------------------------------------ table
def _t_true(row: dict[str, Any]) -> str:
    if row["offline"] != "ok":
        return row["offline"]
    return f"{row['T_true']:.3f}" if row["true_feasible"] else "infeasible"


def markdown(res: dict[str, Any]) -> str:
    """One row per circle: its geometry and T_true, then per method status, Δp_true, inversions
    and e_max (blanked unless the run reached s = 1: :func:`~opvc_runtime.app.table.shown_metrics`)."""
    from opvc_runtime.app.table import format_value, row_flags, shown_metrics

    labels = res["methods"]
    head = ["circle", "centre (m)", "r (m)", "ψ (°)", "T_true (s)"]
    for lab in labels:
        head += [f"{lab} status", "Δp_true", "inv", "e_max (mm)"]
    head.append("flags")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in res["circles"]:
        cells = [row["circle"], "(" + ", ".join(f"{v:.3f}" for v in row["centre_m"]) + ")",
                 f"{row['radius_m']:.3f}", f"{row['plane_angle_deg']:.1f}", _t_true(row)]
        runs = {r["label"]: r for r in row["runs"]}
        flags = [f"{r['label']}: {f}" for r in row["runs"] for f in row_flags(r)]
        for lab in labels:
            r = runs.get(lab)
            if r is None:
                cells += ["not run", "-", "-", "-"]
                continue
            v = shown_metrics(r)
            cells += [r["status"], format_value("dp_true", v.get("dp_true")),
                      str(r.get("bound_inversions", "-")), format_value("emax_mm", v.get("emax_mm"))]
        cells.append("; ".join(flags))
        lines.append("| " + " | ".join(cells) + " |")
    d = res["distribution"]
    lines += ["", f"{res['n']} circles of `random_vertical_circles(n={res['n']}, seed={res['seed']})`, "
              f"every draw shown: centre distance ρ ~ U{list(d['rho_m'])} m, height h ~ U{list(d['h_m'])} m, "
              f"radius r ~ U{list(d['r_m'])} m, plane angle ψ ~ U{list(d['psi_deg'])}° about z; tool down, "
              f"true masses ×{d['mass_scale']}. Each method with its defaults. Δp_true = (T − T_true)/T_true; "
              "metrics of a run that did not reach s = 1 are blanked; inv: bound inversions of (6); "
              "flags as in `opvc reproduce`.", ""]
    lines += [summary_line(res, lab) for lab in labels]
    return "\n".join(lines) + "\n"


def summary_line(res: dict[str, Any], label: str) -> str:
    """How many circles ``label`` finished with no inversion, and its worst Δp_true where a
    true-model profile exists."""
    runs = [(row, r) for row in res["circles"] for r in row["runs"] if r["label"] == label]
    clean = sum(r["status"] == "finished" and r.get("bound_inversions") == 0 for _, r in runs)
    dps = [(r["dp_true"], row["circle"]) for row, r in runs
           if row["true_feasible"] and r["status"] == "finished" and r.get("dp_true") is not None]
    feasible = sum(bool(row["true_feasible"]) for row in res["circles"])
    worst = max(dps) if dps else None
    tail = f"; worst Δp_true {100 * worst[0]:.1f} % ({worst[1]})" if worst else ""
    return (f"- {label}: finished with no inversion on {clean} of {len(res['circles'])} circles; "
            f"finished on {len(dps)} of the {feasible} with a true-model profile{tail}.")


# -------------------------------------------------------------------------------------------- CLI
def cmd_circles(args: argparse.Namespace) -> int:
    res = circles_study(args.n, args.seed, parse_rows(args.methods), args.out,
                        progress=not args.quiet, engine=args.engine)
    if args.json:
        json.dump({k: v for k, v in res.items() if k != "table_md"}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(res["table_md"], end="")
    if args.out:
        print(f"wrote {Path(args.out) / 'results.json'} and {Path(args.out) / 'table.md'}")
    return 0


def add_circles_command(sub) -> None:
    """Register ``opvc circles`` on the ``opvc`` subparsers."""
    from opvc_runtime.app.commands import ENGINE_HELP

    ci = sub.add_parser("circles", help="methods side by side on seeded random vertical circles")
    ci.add_argument("--n", type=int, default=10, help="circles (default 10)")
    ci.add_argument("--seed", type=int, default=0, help="seed of numpy's default_rng (default 0)")
    ci.add_argument("--methods", default=",".join(DEFAULT_METHODS), metavar="M1,M2,...",
                    help=f"labels of {', '.join(ROWS)} (default {','.join(DEFAULT_METHODS)})")
    ci.add_argument("--out", metavar="DIR", help="write results.json and table.md here")
    ci.add_argument("--json", action="store_true", help="print results.json's object on stdout")
    ci.add_argument("--quiet", action="store_true", help="no progress bar")
    ci.add_argument("--engine", choices=("c", "python"), default="c", help=ENGINE_HELP)
    ci.set_defaults(func=cmd_circles)
