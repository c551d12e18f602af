"""The measured trade-offs of opvc_robust's defaults (README, "Robust OPVC").

Two figures, each drawn from ``opvc sweep`` outputs (sweep.json or its directory) and nothing
else, so the same sweeps give the same figure:

``kappa`` — the `cylinder_experiment` line (Δp_true ≤ half of `adaptive_min_k_gamma`'s): over
the braking fraction ``brake_kappa`` κ_b × the noise margin ``margin_sigma`` κ_σ, Δp_true against
the inversions of (6) and against e_max on `cylinder_experiment` (5 seeds), with the adaptive law
and the paper's OPVC of the same conditions, and a cell map that adds, for each (κ_b, κ_σ), the
outcome on the two braking-critical paths (one run each)::

    opvc sweep cylinder_experiment --vary opvc_robust.brake_kappa=0.85,0.9,0.95,1.0 \\
        --vary opvc_robust.margin_sigma=0,0.25,0.5,0.75 --seeds 5 --methods opvc_robust --out G
    opvc sweep cylinder_experiment --vary controller.law=experiment --seeds 5 \\
        --methods adaptive_min_k_gamma,opvc,opvc_robust --out A
    opvc sweep tests/data/brake1.toml --vary opvc_robust.brake_kappa=0.85,0.9,0.95,1.0 \\
        --vary opvc_robust.margin_sigma=0,0.25,0.5,0.75 --seeds 1 --methods opvc_robust --out B1
    (the same for tests/data/brake3.toml --out B3)
    python examples/robust_tradeoff.py kappa G A B1 B3 --noise M --out docs/robust_kappa_tradeoff.png

(M: the noise sweep below; its inversions label the κ_σ axis of the cell map.)

``losses`` — where the time goes on one seed (runs the simulation, two runs)::

    python examples/robust_tradeoff.py losses cylinder_experiment --seed 1 --kappa 0.85,1.0

``noise`` — the noise line (inversions of (6) under σ_q = 1e-5, σ_q̇ = 1e-3, law (18)): Δp_true
against inversions and e_max over ``margin_sigma``, with adaptive and the paper's OPVC::

    opvc sweep cylinder --set sensors.q_noise_std=1e-5 --set sensors.dq_noise_std=1e-3 \\
        --vary opvc_robust.margin_sigma=0,0.5,0.75,1.5,3 --seeds 5 --methods opvc_robust --out M
    opvc sweep cylinder --vary sensors.dq_noise_std=0.001 --set sensors.q_noise_std=1e-5 --seeds 5 \\
        --methods adaptive_min_k_gamma,opvc,opvc_robust --out N
    python examples/robust_tradeoff.py noise M N --out docs/robust_margin_tradeoff.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

KAPPA, MARGIN = "brake_kappa", "margin_sigma"


def load_runs(path: str | Path) -> list[dict]:
    """The runs of one ``opvc sweep`` output (``sweep.json`` or its directory)."""
    p = Path(path)
    return json.loads((p / "sweep.json" if p.is_dir() else p).read_text())["runs"]


def cell_key(run: dict) -> tuple[float, float]:
    """(κ_b, κ_σ) of an opvc_robust run, from the parameters it ran with."""
    return float(run["params"][KAPPA]), float(run["params"][MARGIN])


def passes_braking(run: dict) -> bool:
    """A braking-critical path's acceptance: finished (not overran_end), no inversion,
    Δp_true <= 10 %."""
    return (run["status"] == "finished" and run["bound_inversions"] == 0 and run["dp_true"] is not None
            and run["dp_true"] <= 0.10)


def _median(values):
    return float(np.median(values)) if values else float("nan")


def kappa_summary(grid: list[dict], others: list[dict], brakes: dict[str, list[dict]]) -> dict:
    """Per (κ_b, κ_σ): the cylinder_experiment median/min/max Δp_true, max inversions, max e_max,
    whether every run finished, the braking-path runs; and the adaptive law's medians (the line's
    references: half of its Δp_true, 1.5× its e_max)."""
    adaptive = [r for r in others if r["label"] == "adaptive_min_k_gamma"]
    ad_dp = _median([r["dp_true"] for r in adaptive if r["dp_true"] is not None])
    ad_e = _median([r["emax_mm"] for r in adaptive])
    cells: dict[tuple[float, float], dict] = {}
    for r in grid:
        if r["label"] == "opvc_robust":
            cells.setdefault(cell_key(r), {"runs": []})["runs"].append(r)
    for key, c in cells.items():
        runs = c["runs"]
        dps = [r["dp_true"] for r in runs if r["dp_true"] is not None]
        c.update(dp_median=_median(dps), dp_min=min(dps, default=float("nan")),
                 dp_max=max(dps, default=float("nan")), inv_max=max(r["bound_inversions"] for r in runs),
                 emax_max=max(r["emax_mm"] for r in runs),
                 finished=all(r["status"] == "finished" for r in runs),
                 brakes={name: [r for r in rs if r["label"] == "opvc_robust" and cell_key(r) == key]
                         for name, rs in brakes.items()})
        c["exp_line"] = (c["finished"] and c["inv_max"] == 0 and c["dp_max"] <= 0.05
                         and c["dp_median"] <= ad_dp / 2 and c["emax_max"] <= 1.5 * ad_e)
        c["brake_ok"] = all(rs and all(passes_braking(r) for r in rs) for rs in c["brakes"].values())
    return {"cells": cells, "adaptive_dp": ad_dp, "adaptive_emax": ad_e}


def _brake_text(name: str, runs: list[dict]) -> str:
    if not runs:
        return f"{name} –"
    r = runs[0]
    if passes_braking(r):
        return f"{name} {100 * r['dp_true']:.1f} %"
    if r["status"] != "finished":
        return f"{name} {r['status']}"
    return f"{name} {r['bound_inversions']} inv."


def noise_inversions(path) -> dict[float, str]:
    """Per margin_sigma, the inversions of (6) (median [min, max]) of a noise sweep over it."""
    by: dict[float, list[int]] = {}
    for r in load_runs(path):
        if r["label"] == "opvc_robust":
            by.setdefault(float(r["params"][MARGIN]), []).append(r["bound_inversions"])
    return {m: f"{int(np.median(v))} [{min(v)}, {max(v)}] inv." for m, v in by.items()}


def plot_kappa(grid_path, others_path, brake_paths: dict[str, str], filename, noise_path=None) -> Path:
    """The figure ``kappa`` of the module docstring; ``noise_path``: the noise sweep over
    margin_sigma, whose inversions label the cell map's κ_σ axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid, others = load_runs(grid_path), load_runs(others_path)
    brakes = {name: load_runs(p) for name, p in brake_paths.items()}
    summ = kappa_summary(grid, others, brakes)
    noise = noise_inversions(noise_path) if noise_path else {}
    cells = summ["cells"]
    kappas = sorted({k for k, _ in cells})
    margins = sorted({m for _, m in cells})
    markers = "osDv^<>p"
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1, 1, 1.25]})
    reached = [r for r in grid + others if r.get("dp_true") is not None]
    top = max([100 * r["dp_true"] for r in reached] + [1.0]) * 1.08
    for (k, m), c in sorted(cells.items()):
        color = cmap(kappas.index(k) / max(len(kappas) - 1, 1))
        marker = markers[margins.index(m) % len(markers)]
        y = [100 * r["dp_true"] if r["dp_true"] is not None else top for r in c["runs"]]
        axes[0].scatter([r["bound_inversions"] for r in c["runs"]], y, color=color, marker=marker, s=20,
                        alpha=0.8)
        axes[1].scatter([r["emax_mm"] for r in c["runs"]], y, color=color, marker=marker, s=20, alpha=0.8)
    for label, color, marker, name in (("adaptive_min_k_gamma", "tab:orange", "^", "adaptive, min k_γ"),
                                       ("opvc", "tab:red", "s", "OPVC (paper)")):
        rows = [r for r in others if r["label"] == label]
        y = [100 * r["dp_true"] if r["dp_true"] is not None else top for r in rows]
        axes[0].scatter([r["bound_inversions"] for r in rows], y, color=color, marker=marker, s=30, label=name)
        axes[1].scatter([r["emax_mm"] for r in rows], y, color=color, marker=marker, s=30)
    half = 50 * summ["adaptive_dp"]
    for ax in axes[:2]:
        ax.axhline(half, color="tab:orange", ls="--", lw=1)
        ax.axhline(5.0, color="k", ls=":", lw=1)
        ax.set_ylabel("Δp_true (%)  (did not reach s = 1: top edge)")
        ax.grid(alpha=0.3)
    axes[0].text(0, half, " half of adaptive's median", va="bottom", fontsize=7, color="tab:orange")
    axes[1].axvline(1.5 * summ["adaptive_emax"], color="tab:orange", ls="--", lw=1)
    axes[0].set_xscale("symlog", linthresh=1.0)
    axes[0].set_xlim(left=-0.5)
    axes[0].set_xlabel("bound inversions (6), measured state")
    axes[1].set_xlabel("e_max (mm)  (dashed: 1.5 × adaptive's median)")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="o", color=cmap(i / max(len(kappas) - 1, 1)),
                      label=f"opvc_robust κ_b = {k:g}") for i, k in enumerate(kappas)]
    handles += [Line2D([], [], ls="", marker=markers[i % len(markers)], color="0.4", label=f"κ_σ = {m:g}")
                for i, m in enumerate(margins)]
    handles += axes[0].collections[-2:]  # adaptive, OPVC (labelled above)
    axes[0].legend(handles=handles, fontsize=6.5, loc="upper center", ncol=2)
    # cell map: green = the cylinder_experiment line and both braking paths met
    ax = axes[2]
    img = np.zeros((len(margins), len(kappas), 3))
    for (k, m), c in cells.items():
        i, j = margins.index(m), kappas.index(k)
        ok = c["exp_line"], c["brake_ok"]
        img[i, j] = (0.6, 0.9, 0.6) if all(ok) else (1.0, 0.85, 0.6) if any(ok) else (0.95, 0.6, 0.6)
        text = [f"{100 * c['dp_median']:.2f} % [{100 * c['dp_min']:.1f}, {100 * c['dp_max']:.1f}]"]
        text += [_brake_text(name, rs) for name, rs in c["brakes"].items()]
        ax.text(j, i, "\n".join(text), ha="center", va="center", fontsize=6.5)
    ax.imshow(img, origin="lower", aspect="auto")
    ax.set_xticks(range(len(kappas)), [f"{k:g}" for k in kappas])
    ax.set_yticks(range(len(margins)), [f"{m:g}" + (f"\nnoise: {noise[m]}" if m in noise else "")
                                        for m in margins], fontsize=7)
    ax.set_xlabel("brake_kappa κ_b")
    ax.set_ylabel("margin_sigma κ_σ")
    ax.set_title(f"cylinder_experiment Δp_true median [min, max] (≤ {half:.2f} % needed);\n"
                 "braking paths: Δp_true or what failed. green: all met, orange: one side", fontsize=8)
    fig.suptitle("opvc_robust on cylinder_experiment (law (37), 5 seeds) over κ_b × κ_σ, "
                 "with the adaptive law and the paper's OPVC in the same conditions", fontsize=10)
    fig.tight_layout()
    fig.savefig(filename, dpi=130, metadata={"Software": None})
    plt.close(fig)
    return Path(filename)


def plot_noise(margin_path, others_path, filename) -> Path:
    """The figure ``noise`` of the module docstring (:func:`opvc_runtime.app.figures.plot_tradeoff`)."""
    from opvc_runtime.app.figures import plot_tradeoff_from_sweeps

    return plot_tradeoff_from_sweeps(
        [margin_path, others_path], MARGIN, filename,
        title="cylinder, σ_q = 1e-5, σ_q̇ = 1e-3, law (18), seeds 0-4")


def time_lost(scenario: str, kappas, seed: int, edges=(0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9,
                                                       0.95, 1.0)) -> list[str]:
    """Where opvc_robust loses its time: per stretch of s, the time of the run minus that of the
    true-model TOPP, in % of T_true, for each brake_kappa (defaults otherwise, sensors.seed =
    ``seed``). Two closed-loop runs per κ_b value on the engine ``simulate`` picks."""
    from opvc_runtime.simulation.simulate import build_offline, simulate

    edges = np.asarray(edges, dtype=float)
    lines = []
    for k in kappas:
        off = build_offline(scenario, {"sensors.seed": seed, "opvc_robust.brake_kappa": k})
        pt = off.profile_true
        t_true = np.interp(edges, pt.s, pt.t_nodes)
        r = simulate(off, "opvc_robust", off.scenario.opvc_robust)
        m = r.metrics()
        t_run = np.interp(edges, np.asarray(r.s), np.asarray(r.t))
        lost = 100 * (np.diff(t_run) - np.diff(t_true)) / pt.T
        lines.append(f"κ_b = {k:g}: {m['status']}, Δp_true {100 * m['dp_true']:.2f} %; lost per stretch of s: "
                     + ", ".join(f"[{a:g}, {b:g}] {x:+.2f} %" for a, b, x in zip(edges[:-1], edges[1:], lost)))
    return lines


def print_kappa_table(grid_path, others_path, brake_paths: dict[str, str]) -> None:
    """The cell table behind the figure ``kappa`` (for the README)."""
    summ = kappa_summary(load_runs(grid_path), load_runs(others_path),
                         {name: load_runs(p) for name, p in brake_paths.items()})
    print(f"adaptive_min_k_gamma median Δp_true {100 * summ['adaptive_dp']:.2f} % (half "
          f"{50 * summ['adaptive_dp']:.2f} %), median e_max {summ['adaptive_emax']:.2f} mm")
    print("| κ_b | κ_σ | cylinder_experiment Δp_true | inv. | e_max mm | " +
          " | ".join(brake_paths) + " | all met |")
    for (k, m), c in sorted(summ["cells"].items()):
        print(f"| {k:g} | {m:g} | {100 * c['dp_median']:.2f} [{100 * c['dp_min']:.2f}, {100 * c['dp_max']:.2f}] % | "
              f"{c['inv_max']} | {c['emax_max']:.2f} | "
              + " | ".join(_brake_text("", rs).strip() for rs in c["brakes"].values())
              + f" | {'yes' if c['exp_line'] and c['brake_ok'] else 'no'} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="figure", required=True)
    k = sub.add_parser("kappa", help="cylinder_experiment over brake_kappa x margin_sigma")
    k.add_argument("grid"), k.add_argument("others"), k.add_argument("brake1"), k.add_argument("brake3")
    k.add_argument("--noise", help="the noise sweep over margin_sigma (labels the κ_σ axis)")
    k.add_argument("--out", required=True)
    n = sub.add_parser("noise", help="cylinder under noise over margin_sigma")
    n.add_argument("grid"), n.add_argument("others"), n.add_argument("--out", required=True)
    t = sub.add_parser("losses", help="where the time goes: time lost per stretch of s (runs the simulation)")
    t.add_argument("scenario"), t.add_argument("--seed", type=int, default=1)
    t.add_argument("--kappa", default="0.85,1.0", help="brake_kappa values, comma-separated")
    a = ap.parse_args(argv)
    if a.figure == "losses":
        try:
            kappas = [float(v) for v in a.kappa.split(",")]
        except ValueError:
            print(f"robust_tradeoff.py: --kappa {a.kappa!r} is not a comma-separated list of numbers "
                  "(e.g. 0.85,1.0)", file=sys.stderr)
            return 2
        print("\n".join(time_lost(a.scenario, kappas, a.seed)))
        return 0
    for name in ("grid", "others", "brake1", "brake3", "noise"):
        path = getattr(a, name, None)
        if path is not None and not (Path(path) / "sweep.json" if Path(path).is_dir() else Path(path)).is_file():
            print(f"robust_tradeoff.py: {name}: no sweep.json at {path}; pass an `opvc sweep --out` "
                  "directory (commands: the module docstring)", file=sys.stderr)
            return 2
    if a.figure == "kappa":
        brakes = {"brake1": a.brake1, "brake3": a.brake3}
        print_kappa_table(a.grid, a.others, brakes)
        print(plot_kappa(a.grid, a.others, brakes, a.out, a.noise))
    else:
        print(plot_noise(a.grid, a.others, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
