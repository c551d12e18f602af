"""Figures of the closed-loop runs in the spirit of the paper's Figs. 2 and 3."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from opvc_codegen.mvc import compute_mvc

from opvc_runtime.app.table import ROW_NAMES


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tip_paths(off, results: Sequence, filename: str | Path) -> Path:
    """Fig. 2: the tip path of every run in 3-D against the reference p(s)."""
    plt = _plt()
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    s = np.linspace(0, 1, 1500)
    p = off.path.p(s)
    ax.plot(p[:, 0], p[:, 1], p[:, 2], "k-", lw=2.5, alpha=0.35, label="reference")
    ax.plot([p[0, 0]], [p[0, 1]], [p[0, 2]], "k*", ms=10)
    for r in results:
        tip = r.tip
        name = ROW_NAMES.get(r.label, r.label)
        ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], lw=0.9, label=f"{name} ({r.status})")
        ax2.semilogy(r.s, np.maximum(r.tip_error * 1e3, 1e-4), lw=0.9, label=name)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"Tip path: {off.scenario.name}")
    ax.legend(fontsize=7, loc="upper left")
    ax2.set_xlabel("s")
    ax2.set_ylabel("tip error ‖e‖ (mm)")
    ax2.set_title("Path-tracking error")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    out = Path(filename)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


class MvcCurves:
    """Maximum-velocity curves of the nominal and true models, computed once per scenario."""

    def __init__(self, off, n: int = 1001) -> None:
        self.s = np.linspace(0, 1, n)
        self.nominal = compute_mvc(off.robot, off.joint_path, self.s)
        self.true = compute_mvc(off.robot_true, off.joint_path, self.s)
        self.sd_r = off.profile.s_dot(self.s)
        self.sd_r_true = off.profile_true.s_dot(self.s)


def plot_run(off, result, filename: str | Path, curves: MvcCurves | None = None,
             w_low: float | None = None, w_high: float | None = None) -> Path:
    """Fig. 3 for one run: ṡ with both MVCs, s̈ with its online bounds, γ (and w(s) for OPVC),
    and the most-loaded joint's torque with its limit, all over s."""
    plt = _plt()
    curves = curves or MvcCurves(off)
    r = result
    fig, axs = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    top = 1.5 * float(np.nanmax(curves.sd_r))
    ax = axs[0]
    ax.fill_between(curves.s, np.minimum(curves.nominal.s_dot_max, top), top, color="0.35",
                    alpha=0.35, lw=0, label="above MVC (nominal)")
    ax.fill_between(curves.s, np.minimum(curves.true.s_dot_max, top),
                    np.minimum(curves.nominal.s_dot_max, top), color="0.7", alpha=0.5, lw=0,
                    label="above MVC (true model)")
    ax.plot(curves.s, curves.sd_r, "k:", lw=1.0, label="ṡ_r nominal")
    ax.plot(curves.s, curves.sd_r_true, "k--", lw=0.8, label="ṡ_r true")
    ax.plot(r.s, r.sd, color="tab:blue", lw=1.2, label="ṡ")
    inv = np.asarray([s for _, s in r.inversions])
    if inv.size:
        ax.plot(inv, np.interp(inv, r.s, r.sd), "rx", ms=4, ls="none",
                label=f"bound inversion ({inv.size})")
    ax.set_ylim(0, top)
    ax.set_ylabel("ṡ (1/s)")
    name = ROW_NAMES.get(r.label, r.label)
    T = "-" if r.T is None else f"{r.T:.3f} s"
    ax.set_title(f"{name}: {r.status}, T = {T}, e_max = {r.emax_mm:.3g} mm")
    ax.legend(fontsize=7, ncol=3, loc="lower center")

    ax = axs[1]
    lo = np.clip(r.lo, -200, 200)
    hi = np.clip(r.hi, -200, 200)
    ax.plot(r.s, lo, color="tab:red", lw=0.6, label="s̈_min (online)")
    ax.plot(r.s, hi, color="tab:green", lw=0.6, label="s̈_max (online)")
    ax.plot(r.s, r.sdd, "k-", lw=0.8, label="s̈")
    span = np.nanpercentile(np.abs(r.sdd), 99) if r.sdd.size else 1.0
    ax.set_ylim(-2.5 * span - 0.1, 2.5 * span + 0.1)
    ax.set_ylabel("s̈ (1/s²)")
    ax.legend(fontsize=7, ncol=3, loc="lower center")

    ax = axs[2]
    ax.plot(r.s, r.gamma, "k-", lw=1.0, label="γ")
    if r.method == "opvc":
        ax.plot(r.s, r.gamma_hat, color="tab:orange", lw=0.6, alpha=0.8, label="γ̂_opt = √x*")
        if w_low is not None and w_high is not None:
            w = off.weighting(r.s, w_low, w_high)
            ax.plot(r.s, 0.5 + 0.45 * (w - w_low) / max(w_high - w_low, 1e-12), color="tab:purple",
                    lw=0.8, alpha=0.7, label="w(s) (scaled)")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("γ")
    ax.legend(fontsize=7, ncol=3, loc="lower center")

    ax = axs[3]
    usage = np.abs(r.tau_applied) / r.tau_max
    j = int(np.argmax(np.percentile(usage, 95, axis=0))) if usage.size else 0
    ax.plot(r.s, r.tau_cmd[:, j], color="tab:gray", lw=0.6, label=f"τ_{j + 1} commanded")
    ax.plot(r.s, r.tau_applied[:, j], color="tab:blue", lw=0.9, label=f"τ_{j + 1} applied")
    for sign in (1, -1):
        ax.axhline(sign * r.tau_max[j], color="k", lw=0.8)
    ax.set_ylim(-1.3 * r.tau_max[j], 1.3 * r.tau_max[j])
    ax.set_ylabel(f"τ_{j + 1} (N·m)")
    ax.set_xlabel("s")
    ax.legend(fontsize=7, ncol=2, loc="lower center")
    fig.tight_layout()
    out = Path(filename)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_tradeoff(runs: Sequence[dict], param: str, filename: str | Path, title: str = "") -> Path:
    """opvc_robust's trade-off over one of its parameters (``param``, e.g. ``margin_sigma``):
    Δp_true against the bound inversions (6) and against e_max, one point per run (sweep rows:
    ``label``, ``params``, ``dp_true``, ``bound_inversions``, ``emax_mm``, ``status``), with the
    other methods' runs (adaptive, the paper's OPVC) on the same axes. Runs that did not reach
    s = 1 are drawn at the top edge (Δp_true undefined)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    reached = [r for r in runs if r.get("dp_true") is not None]
    top = max([100 * r["dp_true"] for r in reached] + [1.0]) * 1.08
    groups: dict[str, list[dict]] = {}
    for r in runs:
        key = (f"{ROW_NAMES.get(r['label'], r['label'])}, {param} = {r['params'][param]:g}"
               if r["label"] == "opvc_robust" else ROW_NAMES.get(r["label"], r["label"]))
        groups.setdefault(key, []).append(r)
    cmap = plt.get_cmap("viridis")
    robust = [k for k in groups if k.startswith(ROW_NAMES["opvc_robust"])]
    for key, rows in groups.items():
        if key in robust:
            color, marker = cmap(robust.index(key) / max(len(robust) - 1, 1)), "o"
        else:
            color, marker = ("tab:red", "s") if "OPVC" in key else ("tab:orange", "^")
        y = [100 * r["dp_true"] if r.get("dp_true") is not None else top for r in rows]
        axes[0].scatter([r["bound_inversions"] for r in rows], y, color=color, marker=marker, label=key,
                        s=22, alpha=0.85)
        axes[1].scatter([r["emax_mm"] for r in rows], y, color=color, marker=marker, s=22, alpha=0.85)
    axes[0].set_xscale("symlog", linthresh=1.0)
    axes[1].set_xscale("log")
    axes[0].set_xlabel("bound inversions (6), measured state")
    axes[1].set_xlabel("e_max (mm)")
    for ax in axes:
        ax.set_ylabel("Δp_true (%)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(filename, dpi=130)
    plt.close(fig)
    return Path(filename)


def plot_tradeoff_from_sweeps(sweeps: Sequence[str | Path], param: str, filename: str | Path,
                              labels: Sequence[str] = ("opvc_robust", "adaptive_min_k_gamma", "opvc"),
                              title: str = "") -> Path:
    """:func:`plot_tradeoff` from ``opvc sweep`` outputs (each a ``sweep.json`` or its directory):
    the runs of ``labels`` from all of them (e.g. one sweep of opvc_robust over ``param`` and one
    of the other methods in the same conditions)."""
    import json

    runs = []
    for p in sweeps:
        p = Path(p)
        data = json.loads((p / "sweep.json" if p.is_dir() else p).read_text())
        runs += [r for r in data["runs"] if r["label"] in labels]
    return plot_tradeoff(runs, param, filename, title)
