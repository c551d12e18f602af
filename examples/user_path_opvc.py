"""A user-defined path from a scenario file, planned offline and tracked with OPVC in DART.

    python examples/user_path_opvc.py [examples/vertical_circle.toml]

Same as `opvc simulate examples/vertical_circle.toml --method opvc` (and `--method opvc_robust`),
step by step.
"""

import sys
from pathlib import Path

from opvc_codegen.pipeline import run_offline
from opvc_codegen.scenario import load_scenario
from opvc_runtime.simulation.simulate import simulate

scenario_file = sys.argv[1] if len(sys.argv) > 1 else Path(__file__).with_name("vertical_circle.toml")
scenario = load_scenario(scenario_file)

# Offline: IK -> joint path, convex TOPP (23)-(27) on the nominal and the true model, regions.
off = run_offline(scenario)
print(f"{scenario.name}: T_nominal = {off.T_nominal:.3f} s, T_true = {off.T_true:.3f} s")
print("weighted regions (w = w_high):", [(round(a, 3), round(b, 3)) for a, b in off.weighted_regions])

# Online through the generated C QP solvers, computed torque (18), DART plant: the paper's OPVC
# (31)-(36) with its 4 % horizon (it runs away on this path: the braking distance is longer than
# the horizon) and the robust OPVC (README, "Robust OPVC"), same defaults as on every scenario.
for name, method in (("OPVC", "opvc"), ("OPVC robust", "opvc_robust")):
    m = simulate(off, method, scenario.params(method)).metrics()
    if m["T"] is None:
        print(f"{name}: {m['status']} ({m['message']}), bound inversions = {m['bound_inversions']}")
        continue
    print(f"{name}: {m['status']}, T = {m['T']:.3f} s (Δp_true = {m['dp_true']:+.1%}), "
          f"e_max = {m['emax_mm']:.3f} mm, mean γ = {m['gamma_mean']:.3f}, "
          f"bound inversions = {m['bound_inversions']}")
