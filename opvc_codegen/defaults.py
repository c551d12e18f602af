"""The toolchain's defaults, each in one place (no dependencies: every layer may import it).

Scenario keys default to these (:mod:`opvc_codegen.scenario`), and so do the library sizes and the
solvers' signatures that do not take them from a scenario.
"""

#: joint count of the default robot, the Panda (Sec. IV); sizes otherwise come from the model
N_JOINTS = 7
#: OPVC horizon N (eq. 31-36; N = 5: Table II)
OPVC_N = 5
#: nodes of robust OPVC's braking look-ahead (``[opvc_robust] brake_N``; docs/robust.md)
BRAKE_N = 45
#: TOPP grid intervals K (eq. 23-27; the scenarios' default)
TOPP_K = 1000
#: the TOPP (23)-(27) backend of the offline pipeline, ``solve_topp`` and ``opvc topp --solver``:
#: the generated tridiagonal interior point (opvc_codegen/topp_fast.py; T within ~1e-6 of IPOPT's,
#: tests/test_topp_fast.py, at a few ms instead of ~1 s per K = 1000 solve); the others
#: (opvc_codegen.topp_solvers.BACKENDS) stay selectable
TOPP_BACKEND = "tridiag"
#: the backend ``solve_topp`` re-solves with when "tridiag" stops without a verdict (its iteration
#: limit: a Newton pivot broke down, e.g. the vertical circle's true model at K = 500)
TOPP_FALLBACK = "ipopt"
#: a joint with |β1| <= BETA_EPS does not bound s̈ in the online bounds (6) (its torque does not
#: depend on s̈); the bounds of the Python reference and of the generated step
BETA_EPS = 1e-12

# the closed loop (runtime/simulation/loop.py says what each means)
#: control period dt (s): the 1 kHz loop of Sec. IV
CONTROL_DT = 1e-3
#: a stall: ṡ = 0 for this long (s) of consecutive steps away from the end
STALL_TIME = 0.5
#: the reference at rest this close to s = 1 has arrived
END_TOL = 1e-5
#: the window (s) after the end in which the tip's overshoot is watched
SETTLE_TIME = 0.5
