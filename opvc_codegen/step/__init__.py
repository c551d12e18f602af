"""The whole 1 kHz control step as CasADi functions, generated into C.

One kernel per (method, control law, robot): ``pvc``, ``adaptive``, ``opvc`` (N = 5 and N = 10,
the generated QP horizons) and ``opvc_robust`` (:func:`build_robust_kernel`) × computed torque
(18) / the experiment's law (37), in five libraries per robot (:func:`artifact_name`: ``_ct``,
``_exp``, ``_ct_n10``, ``_exp_n10``, ``robust``; the paper's Panda ``_ct`` and ``_exp`` committed
(:data:`STEP_ARTIFACTS`), every other built-in and a user's URDF generated on first use,
:func:`source_dir`). The inversion policy (``saturate`` / ``least_violation``) and every gain,
limit and method parameter are run-time data (``par``), so one library serves every scenario of
its robot's nominal model; every layout is sized by the joint count (:func:`layout`). The
rigid-body dynamics of the *nominal* model are compiled in (:mod:`opvc_codegen.casadi_dynamics`,
from the pinocchio model's own parameters); :func:`model_fingerprint` identifies them and the
loader refuses another model. The path and profile tables are data too: a small hand-written C lookup
(``templates/step_wrapper.c``) locates s on the joint path, the TOPP profile and the horizon cells
and hands the kernel pointers into the caller's tables (no copy), which is why the tables are not
embedded — one compiled library serves every path, and a path change needs no code generation.

What one kernel computes, in the order of the Python reference (``runtime/simulation/simulate.py``,
``runtime/control/`` bounds, pvc, opvc, robust, ``runtime/control/controller.py``, ``runtime/simulation/sensors.py``), operation for
operation so that both agree to rounding:

1. hold last valid: the measurement (q_m, q̇_m) if every entry is finite, else the held (q, q̇)
   of the state (fault flag 1) — the measurement never reaches τ when it is lost;
2. q̇_r = f' ṡ; the law's feedback fb: (18) Δv = K_q (f − q) + D_q (q̇_r − q̇), (37)
   K_q Δq + D_q Δq̇ (diagonal gains);
3. the method's γ update (:data:`STEP_METHODS`): none (PVC), implicit Euler of (17) (adaptive),
   QP (33)-(36) + the low-pass on γ (OPVC; the QP is :func:`opvc_codegen.qp_explicit.build_explicit_solver`
   called as a sub-function, and its rows use the law's (dv_k, τ_c) split of (34));
4. u of (13)/(14) with the end-of-path rule (terminal stop or guard), the online bounds (6) from
   τ = β1 s̈ + β2 of the law in force, inverted flag (eq. 11), s̈ = sat(u) or the least-violation
   s̈ (a conditional sub-function, evaluated only on inverted steps with that policy);
5. q̈_r = f' s̈ + f'' ṡ², τ of the law; τ clipped to the plant limits (saturated flag);
6. the path state integrated with s̈ held over the step (forward motion, eq. 7) and the end
   events of ``simulate`` (reached s = 1, came to rest within end_tol, stall, non-finite).

With ``par[settle] = 1`` the same kernel runs the settle window after the end (q_r = f(1),
q̇_r = q̈_r = 0: s̈ forced to 0 at (s, ṡ) = (1, 0)). The output row also carries q_r, q̈_r and the
feedback fb, so a caller can drive a stand-in plant (generated/example/).

Adding a method (e.g. a robust OPVC): write its γ update as a function of :class:`StepSymbols`
(its own state in ``S["mstate"]``, parameters in ``P["mpar"]``), optionally an ``adjust`` of u and
of the torque model of the bounds, and register a :class:`StepMethod` in :data:`STEP_METHODS`
(horizon tables and the QP come with ``horizon=True``); the C template and the Python loader
need no change, and the agreement tests of tests/test_step.py take the new row.

The package, by concept: :mod:`.layouts` (the data layouts and event codes), :mod:`.methods` (the
method registry and the library/kernel names), :mod:`.laws` (the laws (18), (37)), :mod:`.bounds`
(the bounds (6), the inversion policies), :mod:`.robust` (opvc_robust's functions),
:mod:`.robots` (the compiled nominal models), :mod:`.kernel` (the kernels) and :mod:`.library`
(the libraries as artifacts). Its public names are re-exported here."""

from .kernel import build_kernel, build_robust_kernel
from .layouts import (DEFAULT_LAYOUT, EVENT_DIVERGED, EVENT_END, EVENT_NAMES, EVENT_NONE, EVENT_PLANT,
                     EVENT_REST, EVENT_STALL, EVENT_STATE, LOCAL, LOCAL_FIELDS, MEAS, MEAS_FIELDS, NB_CELL,
                     NJ, NL_CELL, NLOCAL, NMEAS, NMPAR, NMSTATE, NOUT, NP_CELL, NPAR, NSTATE, OUT,
                     OUT_FIELDS, PAR, PAR_FIELDS, STATE, STATE_FIELDS, StepLayout, layout, nmstate)
from .library import (BUILTIN_STEP_ARTIFACTS, GENERATOR_VERSION, REGENERATE_HINT, ROBUST_DESCRIPTION,
                      STEP_ARTIFACTS, exports,
                      register, source_dir, step_artifact, step_files, step_hash, tip_frame, work_table,
                      work_table_of_headers)
from .methods import (ARTIFACT, BUILTIN_STEP_ROBOTS, LAWS, LIBRARY_KINDS, ROBUST_ARTIFACT, ROBUST_M,
                      ROBUST_METHOD, ROBUST_N, STEP_HORIZON, STEP_METHODS, StepMethod, StepSymbols,
                      artifact_name, artifact_of, kernel_name, kernel_names, library_kind, parse_artifact,
                      qp_horizons)
from .robots import StepRobot, model_fingerprint, robot_key, step_robot
from .robust import (NRSTATE, ROBUST_MPAR, ROBUST_PAR, ROBUST_STATE, RSTATE, robust_brake_step_function,
                     robust_braking_function, robust_core_function, robust_denoised_bounds_function, robust_estimate_function,
                     robust_qp_data_function, robust_weights_function, robust_window_mask)
