"""The paper's Table II (and a simulated Table IV analogue) as Markdown, our values beside the paper's.

Published numbers are quoted from Jia et al., Tables II and IV; absolute times differ from ours
because their Panda model differs (see README): compare the relations between methods.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

from opvc_codegen.status import RunStatus

# Table II (simulation, cylindrical). None = "-" in the paper.
PAPER_TABLE_II: dict[str, dict[str, float | None]] = {
    "nominal": {"T": 5.88},
    "true": {"T": 6.09},
    "pvc": {"rmse_mm": 223, "emax_mm": 731, "T": 5.82, "dp_nom": -0.011, "dp_true": -0.045},
    "adaptive_paper_k_gamma": {"rmse_mm": 1.22, "emax_mm": 2.04, "T": 7.89, "dp_nom": 0.343,
                               "dp_true": 0.295, "gamma_mean": 0.74, "k_gamma": 1900},
    "opvc": {"rmse_mm": 1.22, "emax_mm": 2.09, "T": 6.23, "dp_nom": 0.060, "dp_true": 0.022,
             "gamma_mean": 0.94, "k_gamma": 200, "w_high": 1.5e3, "w_low": 50, "delta_s": 0.04, "N": 5},
}
# Table III (experiment, cylindrical; law (37) on the real Panda).
PAPER_TABLE_III: dict[str, dict[str, float | None]] = {
    "nominal": {"T": 5.878},
    "pvc": {"rmse_mm": 3.32, "emax_mm": 11.82, "T": 5.955, "dp_nom": 0.013},
    "adaptive_paper_k_gamma": {"rmse_mm": 2.35, "emax_mm": 4.98, "T": 6.947, "dp_nom": 0.182,
                               "gamma_f": 0.738, "gamma_mean": 0.847, "k_gamma": 200},
    "opvc": {"rmse_mm": 2.93, "emax_mm": 6.91, "T": 5.991, "dp_nom": 0.019, "gamma_f": 0.999,
             "gamma_mean": 0.976, "k_gamma": 200, "w_high": 5e3, "w_low": 50, "delta_s": 0.04, "N": 5},
}
# Table IV (experiment, zig-zag; the paper has no zig-zag simulation).
PAPER_TABLE_IV: dict[str, dict[str, float | None]] = {
    "nominal": {"T": 1.469},
    "pvc": {"rmse_mm": 5.22, "emax_mm": 11.99, "T": 1.481, "dp_nom": 0.008},
    "adaptive_paper_k_gamma": {"rmse_mm": 2.18, "emax_mm": 3.43, "T": 1.979, "dp_nom": 0.347,
                               "gamma_f": 0.682, "gamma_mean": 0.730, "k_gamma": 200},
    "opvc": {"rmse_mm": 2.18, "emax_mm": 3.47, "T": 1.967, "dp_nom": 0.339, "gamma_f": 0.999,
             "gamma_mean": 0.751, "k_gamma": 200, "w_high": 5e3, "w_low": 100, "delta_s": 0.06, "N": 5},
}

COLUMNS = [
    ("rmse_mm", "RMSE (mm)"), ("emax_mm", "e_max (mm)"), ("T", "T (s)"),
    ("dp_nom", "Δp_nom"), ("dp_true", "Δp_true"), ("gamma_mean", "γ̄"),
    ("k_gamma", "k_γ"), ("w_high", "w_h"), ("w_low", "w_l"), ("delta_s", "Δs"), ("N", "N"),
    ("gamma_f", "γ_f"), ("end_speed", "end ṡ (1/s)"), ("settle_emax_mm", "settle e_max (mm)"),
    ("sensor_faults", "sensor faults"), ("rate_limited_steps", "rate-limited steps"),
]
#: The experiments' layout (Tables III/IV: Δp_true replaced by γ_f), then the honest-end columns.
EXPERIMENT_COLUMNS = [
    ("rmse_mm", "RMSE (mm)"), ("emax_mm", "e_max (mm)"), ("T", "T (s)"), ("dp_nom", "Δp_nom"),
    ("gamma_f", "γ_f"), ("gamma_mean", "γ̄"), ("k_gamma", "k_γ"), ("w_high", "w_h"), ("w_low", "w_l"),
    ("delta_s", "Δs"), ("N", "N"), ("dp_true", "Δp_true"), ("end_speed", "end ṡ (1/s)"),
    ("settle_emax_mm", "settle e_max (mm)"), ("sensor_faults", "sensor faults"),
    ("rate_limited_steps", "rate-limited steps"),
]
_PERCENT = {"dp_nom", "dp_true", "delta_s"}
ROW_NAMES = {
    "nominal": "Nominal", "true": "True", "pvc": "PVC", "pvc_least_violation": "PVC (least violation)",
    "adaptive_min_k_gamma": "PVC+adapt. (min k_γ)", "adaptive_paper_k_gamma": "PVC+adapt. (paper k_γ)",
    "opvc": "OPVC",
    "opvc_robust": "OPVC (robust, beyond the paper)",
    "conservative": "PVC on the τ/(1+ε) plan (beyond the paper)",
    "opvc_replan": "OPVC (re-plan, beyond the paper)",
}


def format_value(key: str, value) -> str:
    """A table cell: ``value`` of the column ``key`` ('-' for None/NaN; fractions as per cent)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if key in _PERCENT:
        return f"{100 * value:.1f}%"
    if key == "N":
        return str(int(value))
    if key in ("w_high", "w_low", "k_gamma"):
        return f"{value:g}"
    if key == "T":
        return f"{value:.2f}"
    if key in ("gamma_mean", "gamma_f"):
        return f"{value:.3f}"
    if key == "end_speed":
        return f"{value:.4f}"
    if key in ("sensor_faults", "rate_limited_steps"):
        return str(int(value))
    return f"{value:.3g}" if abs(value) >= 100 else f"{value:.2f}"


#: Metrics that describe a run along the whole path: blanked when it did not reach s = 1.
PATH_METRICS = ("rmse_mm", "emax_mm", "T", "dp_nom", "dp_true", "gamma_mean", "gamma_f",
                "end_speed", "settle_emax_mm")


def shown_metrics(row: Mapping) -> dict:
    """``row`` with the path metrics set to None unless the run reached s = 1 (``finished`` or
    ``overran_end``): a did_not_finish/diverged run's partial numbers are not comparable."""
    out = dict(row)
    if row.get("status") not in (None, "-", RunStatus.FINISHED, RunStatus.OVERRAN_END):
        for k in PATH_METRICS:
            out[k] = None
    if row.get("method") in ("pvc", "conservative"):
        out["gamma_mean"] = out["gamma_f"] = None  # γ ≡ 1, not a scaling method
    return out


def row_flags(row: Mapping) -> list[str]:
    """Warnings a reader must see beside the numbers."""
    flags = []
    T, T_true = row.get("T"), row.get("T_true")
    if row.get("status") == RunStatus.OVERRAN_END and row.get("end_speed") is not None:
        flags.append(f"overran the end at ṡ = {row['end_speed']:.3g} 1/s")
    reached = row.get("status") in (RunStatus.FINISHED, RunStatus.OVERRAN_END)
    if reached and T is not None and T_true is not None and T < T_true:  # (a diverged row's T is
        flags.append("T < T_true")                                      # blanked, not flagged)
    if row.get("k_gamma_search") == K_GAMMA_NONE:
        flags.append(f"k_γ search: {K_GAMMA_NONE}")
    return flags


#: ``k_gamma_search`` of an ``adaptive_min_k_gamma`` row when no candidate k_γ was inversion-free.
K_GAMMA_NONE = "none inversion-free"


def paper_table(scenario) -> tuple[str, Mapping[str, Mapping], list[tuple[str, str]]]:
    """(title, the paper's values, columns) that ``opvc reproduce`` sets beside ``scenario``'s rows:
    with the experiment's law (37), Table III (cylinder) or IV (zig-zag) in their layout; else
    Table II (the cylinder with Table I's cylindrical limits) or the Table IV analogue."""
    robot = getattr(scenario, "robot_model", "panda")
    if robot != "panda":  # the paper's values are the Panda's: nothing to set beside another arm
        return f"Table II layout ({robot or 'URDF'}, simulation; no paper values)", {}, COLUMNS
    cyl = scenario.path.builtin == "cylinder" and scenario.torque_limits == "cylindrical"
    if scenario.law == "experiment":
        if cyl:
            return "Table III (experiment, in simulation)", PAPER_TABLE_III, EXPERIMENT_COLUMNS
        return "Table IV (experiment, in simulation)", PAPER_TABLE_IV, EXPERIMENT_COLUMNS
    if cyl:
        return "Table II (simulation)", PAPER_TABLE_II, COLUMNS
    return "Table IV analogue (simulation)", PAPER_TABLE_IV, COLUMNS


def row_values(row: Mapping, columns=None) -> dict[str, float | None]:
    """Flatten a results.json row (metrics + params) into the table's columns."""
    shown = shown_metrics(row)
    vals: dict[str, float | None] = {k: shown.get(k) for k, _ in (columns or COLUMNS)}
    params = row.get("params") or {}
    for col in ("k_gamma", "w_high", "w_low", "delta_s", "N"):
        if col in params:
            vals[col] = params[col]
    return vals


def markdown_table(rows: Iterable[Mapping], title: str, paper: Mapping[str, Mapping],
                   columns: list[tuple[str, str]] | None = None) -> str:
    """Our rows with the paper's value in brackets in every cell that the paper reports
    (``columns``: default :data:`COLUMNS`, Table II's; :data:`EXPERIMENT_COLUMNS` for III/IV)."""
    columns = COLUMNS if columns is None else columns
    head = "| " + " | ".join([title, "status", "inversions"] + [c for _, c in columns] + ["flags"]) + " |"
    sep = "|" + "---|" * (len(columns) + 4)
    lines = [head, sep]
    for row in rows:
        label = row["label"]
        ours = row_values(row, columns)
        ref = paper.get(label, {})
        inv = str(row.get("bound_inversions", "-"))
        if row.get("own_inversions") is not None:  # opvc_robust: also against its own bounds
            inv += f" (own {row['own_inversions']})"
        cells = [ROW_NAMES.get(label, label), str(row.get("status", "-")), inv]
        for key, _ in columns:
            cell = format_value(key, ours.get(key))
            if ref.get(key) is not None:
                cell += f" ({format_value(key, ref[key])})"
            cells.append(cell)
        cells.append("; ".join(row_flags(row)))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Values in brackets: the paper's published numbers. Times differ in absolute terms "
                 "(different Panda inertial model); the relations between the methods are what "
                 "reproduces. Metrics of a run that did not reach s = 1 are blanked; "
                 "overran_end: reached s = 1 still moving (end ṡ > 1e-3 1/s). Inversions: of the bounds "
                 "(6) from the measured state; opvc_robust's \"own\": of its de-noised bounds.")
    return "\n".join(lines) + "\n"
