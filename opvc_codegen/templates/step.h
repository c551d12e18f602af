/* @NAME@: the 1 kHz control step of opvc, generated (template opvc_codegen/templates/step.h).
 *
 * Formulation hash @HASH@
 * Nominal model fingerprint @FINGERPRINT@ (the rigid-body parameters compiled into the kernels:
 * @MODEL@, @NJ@ joints).
 * Include one step header per translation unit (each defines the same OPVC_STEP_* layout names).
 *
 * One function per (method, law) below. Every call:
 *   state  double[OPVC_STEP_NSTATE], read and overwritten with the next state (path state s, s_dot,
 *          gamma, x_prev, stall counter, the last valid measurement);
 *   meas   double[OPVC_STEP_NMEAS]: q, dq (the plant state; used as the measurement when
 *          par[OPVC_STEP_PAR_MEAS_IS_TRUE] = 1), then q_m, dq_m (the measurement; NaN = lost);
 *   out    double[OPVC_STEP_NOUT]: tau (the command), tau_applied (clipped to par tau_plant),
 *          the trace values of opvc_runtime.simulate (s, s_dot, s_ddot, u, gamma, gamma_hat, x*,
 *          QP status (-1 none, 0 optimal, 1 infeasible, 2 invalid input), the bounds (6) lo/hi,
 *          inverted flag (eq. 11), sensor-fault flag, saturated flag), the next path state and
 *          the event code (also the return value; OPVC_STEP_EVENT_*; -1: internal error).
 * Tables (joint path, TOPP profile, horizon cells, weighting regions) and parameters are the
 * caller's, passed by pointer in opvc_step_data (sizes at run time, never copied).
 * No malloc, no I/O, no static mutable state: reentrant and thread-safe; the work arrays
 * (sizes in generated/README.md) live on the caller's stack. Never build with -ffast-math.
 */
#ifndef @GUARD@
#define @GUARD@
#ifdef __cplusplus
extern "C" {
#endif

#define OPVC_STEP_NJ @NJ@
#define OPVC_STEP_NLOCAL @NLOCAL@
#define OPVC_STEP_NP_CELL @NP_CELL@  /* per horizon cell: A0, A1, A2, G, dG, each double[NJ] */
#define OPVC_STEP_NB_CELL @NB_CELL@  /* per horizon cell: B, dB, each double[NJ][NJ] row-major */
#define OPVC_STEP_NL_CELL @NL_CELL@  /* per cell, opvc_robust's look-ahead: G1, dG1, G2, dG2, each double[NJ] */
#define OPVC_STEP_FORMULATION_HASH @NAME@_formulation_hash
#define OPVC_STEP_HASH "@HASH@"
#define OPVC_STEP_MODEL_FINGERPRINT "@FINGERPRINT@"
@LAYOUT@

typedef struct opvc_step_data {
  /* joint path q_r = f(s): quintic Hermite on path_n nodes (opvc_codegen.joint_path.JointPath) */
  long long path_n;           /* M >= 2 */
  const double* path_s;       /* double[M], strictly increasing */
  const double* path_coef;    /* double[M-1][6][NJ]: monomial coefficients per interval */
  /* TOPP profile (opvc_codegen.topp.ToppProfile): s_dot_r^2 = b linear, s_ddot_r = a per interval */
  long long prof_n;           /* K + 1 >= 2 */
  const double* prof_s;       /* double[K+1] */
  const double* prof_b;       /* double[K+1] */
  const double* prof_a;       /* double[K] */
  /* horizon cells (nodes and midpoints of the profile): OPVC rows (34) only */
  long long cell_n;           /* C = 2K */
  const double* cell_s;       /* double[C+1] */
  const double* cell_P;       /* double[C][OPVC_STEP_NP_CELL] */
  const double* cell_B;       /* double[C][OPVC_STEP_NB_CELL] */
  /* weighting w(s) of (33): w_high on [regions[2i], regions[2i+1]], w_low elsewhere */
  long long n_regions;
  const double* regions;      /* double[n_regions][2] */
  double w_low, w_high;
  double delta_step;          /* horizon spacing delta_s / (N - 1) */
  const double* par;          /* double[OPVC_STEP_NPAR] */
  /* opvc_robust only (NULL / 0 otherwise): the look-ahead grid s_j = min(s + j look_step, 1) */
  const double* cell_L;       /* double[C][OPVC_STEP_NL_CELL]: Gamma1, its slope, Gamma2, its slope */
  long long prof_uniform;     /* 1: prof_s is uniform (ToppProfile._uniform), cells located by arithmetic */
  double prof_inv_h;          /* 1 / (prof_s[1] - prof_s[0]) */
  double look_step;           /* brake_horizon / brake_N */
  const double* mask;         /* double[N][M+1]: the online-w window of each horizon point */
} opvc_step_data;

/* the loop entries <kernel>_row(L, i) write output row i of L->trace (double[rows][NOUT]) and
 * copy its applied (clipped) torque to L->cmd (double[NJ]); same state and event semantics */
typedef struct opvc_step_loop {
  const opvc_step_data* d;
  double* state;
  const double* meas;
  double* trace;
  double* cmd;
} opvc_step_loop;

const char* @NAME@_formulation_hash(void);
const char* @NAME@_model_fingerprint(void);
@EXTRA_PROTOS@/* sizes[0..5] = NSTATE, NMEAS, NPAR, NOUT, NLOCAL, NJ (a loader checks them) */
void @NAME@_layout(long long* sizes);

@PROTOS@

/* every kernel, for tables of function pointers: X(name, method, law, N) */
#define OPVC_STEP_KERNELS(X) \
@KERNEL_LIST@
typedef int (*opvc_step_fn)(const opvc_step_data* d, double* state, const double* meas, double* out);

#ifdef __cplusplus
} /* extern "C" */
#endif
#endif /* @GUARD@ */
