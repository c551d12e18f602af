"""The outputs of ``opvc sweep`` (:mod:`opvc_runtime.app.sweep`): the rows as CSV, the summary per
(cell, label) as text and markdown, and one figure per varied key."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path
from typing import Any, Sequence


def toml_text(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def tick(v: Any) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else toml_text(v)


def cell_name(values: dict[str, Any]) -> str:
    return " ".join(f"{k}={toml_text(v)}" for k, v in values.items()) or "(base)"


def fill_keys(runs: list[dict[str, Any]]) -> None:
    """Every row gets every key (None where a run has no value: error rows, k_gamma_tried)."""
    keys: dict[str, None] = {}
    for r in runs:
        keys.update(dict.fromkeys(r))
    for r in runs:
        for k in keys:
            r.setdefault(k, None)


def write_csv(runs: list[dict[str, Any]], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in runs for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for r in runs:
            w.writerow(["" if r.get(k) is None else
                        json.dumps(r[k]) if isinstance(r[k], (list, dict)) else r[k] for k in keys])


# ---------------------------------------------------------------------------------------- summary
def _spread(values: list[float]) -> dict[str, float] | None:
    vals = sorted(v for v in values if v is not None and math.isfinite(v))
    if not vals:
        return None
    n = len(vals)
    med = vals[n // 2] if n % 2 else 0.5 * (vals[n // 2 - 1] + vals[n // 2])
    return {"median": med, "min": vals[0], "max": vals[-1], "n": n}


#: How the summary groups the run statuses (opvc_codegen.status.RunStatus, plus the sweep's
#: ``error``): reached s = 1 and stopped; reached s = 1 still moving (the paper's methods nearly
#: always end so: law (13) leaves ṡ ≈ 0.005-0.055 1/s at s = 1, see the README's Statuses); did
#: not reach s = 1 at all. Bound inversions are counted apart, whatever the status.
STATUS_GROUPS = {"finished": ("finished",), "overran_end": ("overran_end",),
                 "failed": ("did_not_finish", "diverged", "rejected", "error")}


def summarize(runs, cells: Sequence[dict[str, Any]], methods: Sequence[str]) -> list[dict[str, Any]]:
    """Per cell and label over the seeds: median and range of Δp_true, e_max, inversions; the
    runs per status group of :data:`STATUS_GROUPS` (``finished``, ``overran_end``, ``failed``),
    the runs with at least one bound inversion (``inverted``), and as before ``not_finished``
    (status other than finished: overran_end counts there) and ``not_finished_or_inverted``."""
    out = []
    for values in cells:
        for label in methods:
            rs = [r for r in runs if r["label"] == label and all(r[k] == v for k, v in values.items())]
            groups = {g: sum(r["status"] in members for r in rs) for g, members in STATUS_GROUPS.items()}
            out.append({
                "cell": values, "label": label, "runs": len(rs),
                "dp_true": _spread([r.get("dp_true") for r in rs]),
                "emax_mm": _spread([r.get("emax_mm") for r in rs]),
                "bound_inversions": _spread([r.get("bound_inversions") for r in rs]),
                **groups,
                "inverted": sum(bool(r.get("bound_inversions")) for r in rs),
                "not_finished": sum(r["status"] != "finished" for r in rs),
                "not_finished_or_inverted": sum(r["status"] != "finished" or bool(r.get("bound_inversions"))
                                                for r in rs),
                "errors": sum(r["status"] == "error" for r in rs),
                "statuses": {s: sum(r["status"] == s for r in rs) for s in dict.fromkeys(r["status"] for r in rs)},
            })
    return out


def _spread_text(sp: dict[str, float] | None, scale: float, fmt: str) -> str:
    """``median [min, max]`` of a :func:`_spread`, scaled; ``-`` when no run gave a value."""
    if sp is None:
        return "-"
    return (f"{format(sp['median'] * scale, fmt)} [{format(sp['min'] * scale, fmt)}, "
            f"{format(sp['max'] * scale, fmt)}]")


def format_summary(summary: Sequence[dict[str, Any]]) -> str:
    """The text table: median [min, max] over the seeds; runs per status group (finished /
    overran_end / failed = did_not_finish, diverged, rejected or error) and runs with inversions."""
    wc = max([4] + [len(cell_name(e["cell"])) for e in summary])
    wl = max([5] + [len(e["label"]) for e in summary])
    counts = ("finished", "overran_end", "failed", "inverted")
    head = (f"{'cell':{wc}s} {'label':{wl}s} {'Δp_true % median [min, max]':30s} "
            f"{'e_max mm median [min, max]':30s} {'inversions':18s} "
            + " ".join(f"{c:>11s}" for c in counts) + "  statuses")
    lines = [head, "-" * len(head)]
    for e in summary:
        lines.append(f"{cell_name(e['cell']):{wc}s} {e['label']:{wl}s} "
                     f"{_spread_text(e['dp_true'], 100, '.1f'):30s} {_spread_text(e['emax_mm'], 1, '.3g'):30s} "
                     f"{_spread_text(e['bound_inversions'], 1, 'g'):18s} "
                     + " ".join(f"{str(e[c]) + '/' + str(e['runs']):>11s}" for c in counts) + "  "
                     + ", ".join(f"{s} {n}" for s, n in e["statuses"].items()))
    return "\n".join(lines)


def format_summary_markdown(summary: Sequence[dict[str, Any]]) -> str:
    """:func:`format_summary` as a markdown table (``summary.md``, what docs/results/ stores)."""
    counts = ("finished", "overran_end", "failed", "inverted")
    lines = ["| cell | method | Δp_true % median [min, max] | e_max mm median [min, max] | inversions | "
             + " | ".join(counts) + " | statuses |",
             "|---" * (6 + len(counts)) + "|"]
    for e in summary:
        lines.append(f"| {cell_name(e['cell'])} | {e['label']} | {_spread_text(e['dp_true'], 100, '.1f')} | "
                     f"{_spread_text(e['emax_mm'], 1, '.3g')} | {_spread_text(e['bound_inversions'], 1, 'g')} | "
                     + " | ".join(f"{e[c]}/{e['runs']}" for c in counts) + " | "
                     + ", ".join(f"{s} {n}" for s, n in e["statuses"].items()) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------- figures
#: Colours of the status groups in the figure's third panel.
STATUS_COLORS = {"finished": "tab:green", "overran_end": "gold", "failed": "tab:red"}


def plot_sweep(result: dict[str, Any], out: Path) -> list[Path]:
    """One figure per varied key: Δp_true, e_max (median line, min–max band over the seeds), the
    runs per status group (stacked bars: finished / overran_end / failed, one bar per label and
    value of the other varied keys, edged in the label's colour) and the runs with bound
    inversions (grouped bars in the label's colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    vary = result["vary"]
    summary = result["summary"]
    paths = []
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ("-", "--", ":", "-.")
    hatches = ("", "//", "..", "xx")
    for key, values in vary.items():
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        xs = list(values) if numeric else list(range(len(values)))
        others = [k for k in vary if k != key]
        combos = list(itertools.product(*[vary[k] for k in others]))
        fig, axes = plt.subplots(1, 4, figsize=(20, 4.4))
        n_lines = len(result["methods"]) * len(combos)
        width = 0.8 / n_lines  # grouped bars of the counts, at the value's index
        for mi, label in enumerate(result["methods"]):
            for oi, combo in enumerate(combos):
                fixed = dict(zip(others, combo))
                ent = [next(e for e in summary if e["label"] == label and e["cell"][key] == v
                            and all(e["cell"][k] == w for k, w in fixed.items())) for v in values]
                name = label + ("" if not fixed else " · " + cell_name(fixed))
                style = dict(color=colors[mi % len(colors)], ls=styles[oi % len(styles)], marker="o", ms=4)
                for ax, metric, scale in ((axes[0], "dp_true", 100.0), (axes[1], "emax_mm", 1.0)):
                    med = [e[metric]["median"] * scale if e[metric] else math.nan for e in ent]
                    lo = [e[metric]["min"] * scale if e[metric] else math.nan for e in ent]
                    hi = [e[metric]["max"] * scale if e[metric] else math.nan for e in ent]
                    ax.plot(xs, med, label=name, **style)
                    ax.fill_between(xs, lo, hi, color=style["color"], alpha=0.15)
                li = mi * len(combos) + oi
                pos = [i + (li - (n_lines - 1) / 2) * width for i in range(len(values))]
                bottom = np.zeros(len(values))
                for group, col in STATUS_COLORS.items():   # stacked: the runs of each status
                    h = np.array([e.get(group, 0) for e in ent], float)
                    axes[2].bar(pos, h, width, bottom=bottom, color=col, edgecolor=style["color"],
                                lw=1.2, hatch=hatches[oi % 4])
                    bottom += h
                axes[3].bar(pos, [e.get("inverted", 0) for e in ent], width, label=name,
                            color=style["color"], hatch=hatches[oi % 4], edgecolor="k", lw=0.3)
        axes[0].set_ylabel("Δp_true (%)")
        axes[1].set_ylabel("e_max (mm)")
        if any(np.isfinite(y).any() and (np.asarray(y) > 0).any() for y in
               (line.get_ydata() for line in axes[1].get_lines())):
            axes[1].set_yscale("log")  # e_max spans decades between methods
        axes[2].set_ylabel(f"runs by status (of {result['seeds']}; bar edge = label)")
        axes[2].legend(handles=[Patch(color=c, label=g + (" (did_not_finish, diverged, rejected, error)"
                                                           if g == "failed" else ""))
                                for g, c in STATUS_COLORS.items()], fontsize=7, loc="upper center",
                       ncol=3, handlelength=1.2, columnspacing=0.8)
        axes[3].set_ylabel(f"runs with bound inversions (of {result['seeds']})")
        for ax, top in ((axes[2], 1.35), (axes[3], 1.05)):   # room for the status legend
            ax.set_ylim(-0.05 * result["seeds"] - 0.1, top * result["seeds"] + 0.1)
            ax.yaxis.get_major_locator().set_params(integer=True)
        for ax in axes:
            ax.set_xlabel(key)
            ax.grid(alpha=0.3)
            if not numeric:
                ax.set_xticks(xs, [tick(v) for v in values])
        for ax in axes[2:]:
            ax.set_xticks(range(len(values)), [tick(v) for v in values])
        axes[0].legend(fontsize=7, handlelength=3)
        fig.suptitle(f"opvc sweep {result['scenario']}: median and min–max over {result['seeds']} seeds")
        fig.tight_layout()
        path = out / f"sweep_{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
