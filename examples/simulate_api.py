"""The Python API for one closed-loop simulation on the built-in cylinder (the paper's Sec. IV).

    python examples/simulate_api.py

Runs PVC+adaptive and OPVC on the same offline data and compares them like Table II.
"""

from opvc_codegen.scenario import OpvcParams
from opvc_runtime.simulation.simulate import build_offline, simulate

offline = build_offline("cylinder")          # IK, nominal and ×1.1 TOPP, critical regions
print(f"T_nominal = {offline.T_nominal:.3f} s, T_true = {offline.T_true:.3f} s")

runs = {
    "adaptive (k_γ = 5)": simulate(offline, "adaptive", {"k_gamma": 5.0}),
    # OpvcParams' defaults are Table II's (k_γ 200, w_high 1.5e3, w_low 50, Δs 0.04, N 5)
    "OPVC (Table II)": simulate(offline, "opvc", OpvcParams()),
}
for name, r in runs.items():
    print(f"{name:20s} {r.status}: T = {r.T:.3f} s, Δp_true = {r.dp_true:+.1%}, "
          f"e_max = {r.emax_mm:.3f} mm, mean γ = {r.gamma_mean:.3f}, inversions = {r.bound_inversions}")

# Traces are arrays over the control steps: s, ṡ, s̈, γ, torques, tip error ...
r = runs["OPVC (Table II)"]
print(f"lowest γ = {r.gamma.min():.3f} at s = {r.s[r.gamma.argmin()]:.3f}; "
      f"{r.saturated_steps} torque-saturated steps of {r.t.size - 1}")
