"""The calibrations the README states, measured (cylinder, masses ×1.1, Table II OPVC parameters).

    python examples/calibrations.py

Prints one line per variant: the OPVC run with

* ε of the critical-region criterion (mvc.critical_regions) at 0.05, 0.1 (default) and 0.2;
* the start region (the critical region that begins at s = 0, the departure from rest on a torque
  limit) weighted with w_high like the others, instead of left at w_low (mvc.weighting_regions);
* α of eq. (13) at 5, 20, 50, 100 (default) and 200.

The IK motion weights W = diag(1, ..., 1, 3) against W = I change the joint path and with it every
row of Table II: `opvc reproduce cylinder --set "ik.motion_weights=[1,1,1,1,1,1,1]"`.
"""

from dataclasses import dataclass, replace

from opvc_codegen import mvc
from opvc_codegen.pipeline import OfflineResult, run_offline
from opvc_codegen.scenario import apply_overrides, load_scenario
from opvc_runtime.simulation.simulate import simulate


@dataclass
class StartRegionWeighted(OfflineResult):
    """The same offline result, but w(s) = w_high on every critical region, the start included."""

    @property
    def weighted_regions(self):
        return [(float(a), float(b)) for a, b in self.critical_regions]

    def weighting(self, s, w_low, w_high):
        return mvc.weighting(s, self.weighted_regions, w_low, w_high)


def line(what: str, off, params) -> None:
    r = simulate(off, "opvc", params)
    m = r.metrics()
    dp = "-" if m["dp_true"] is None else f"{100 * m['dp_true']:.1f} %"
    print(f"{what:34s} {m['status']:15s} inversions {m['bound_inversions']:4d}  Δp_true {dp:>7s}  "
          f"e_max {m['emax_mm']:.3f} mm  γ̄ {m['gamma_mean']:.3f}")


sc = load_scenario("cylinder")
base = run_offline(sc)
for eps in (0.05, 0.1, 0.2):
    off = base if eps == sc.eps else run_offline(apply_overrides(sc, {"critical.eps": eps}))
    regions = ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in off.critical_regions)
    print(f"ε = {eps:g}: critical regions {regions}")
    line(f"  OPVC, ε = {eps:g}", off, sc.opvc)
line("OPVC, start region weighted", StartRegionWeighted(**{k: getattr(base, k) for k in (
    "scenario", "robot", "robot_true", "path", "joint_path", "profile", "profile_true",
    "critical_regions", "critical_points", "infeasible_regions", "timings")}), sc.opvc)
line("OPVC, start region at w_low (default)", base, sc.opvc)
for alpha in (5.0, 20.0, 50.0, 100.0, 200.0):
    line(f"OPVC, α = {alpha:g}", base, replace(sc.opvc, alpha=alpha))
