/* opvc_step_robust_ur5: the 1 kHz control step of opvc, generated (template opvc_codegen/templates/step.h).
 *
 * Formulation hash eee2ae34b60b47b8a097bec48c7d1280b05ccdfc07625ea0379a6335c614d057
 * Nominal model fingerprint 43896fe1b431a116b0a6047250bf6689022ed2702f2e75d9ab19edc18e9eb785 (the rigid-body parameters compiled into the kernels:
 * the nominal ur5 of example-robot-data (ur5_robot.urdf; no locked joints), 6 joints).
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
#ifndef OPVC_OPVC_STEP_ROBUST_UR5_H
#define OPVC_OPVC_STEP_ROBUST_UR5_H
#ifdef __cplusplus
extern "C" {
#endif

#define OPVC_STEP_NJ 6
#define OPVC_STEP_NLOCAL 20
#define OPVC_STEP_NP_CELL 30  /* per horizon cell: A0, A1, A2, G, dG, each double[NJ] */
#define OPVC_STEP_NB_CELL 72  /* per horizon cell: B, dB, each double[NJ][NJ] row-major */
#define OPVC_STEP_NL_CELL 24  /* per cell, opvc_robust's look-ahead: G1, dG1, G2, dG2, each double[NJ] */
#define OPVC_STEP_FORMULATION_HASH opvc_step_robust_ur5_formulation_hash
#define OPVC_STEP_HASH "eee2ae34b60b47b8a097bec48c7d1280b05ccdfc07625ea0379a6335c614d057"
#define OPVC_STEP_MODEL_FINGERPRINT "43896fe1b431a116b0a6047250bf6689022ed2702f2e75d9ab19edc18e9eb785"
/* state (in/out): double[54] */
#define OPVC_STEP_NSTATE 54
#define OPVC_STEP_STATE_S 0
#define OPVC_STEP_STATE_SD 1
#define OPVC_STEP_STATE_GAMMA 2
#define OPVC_STEP_STATE_X_PREV 3
#define OPVC_STEP_STATE_ZERO_RUN 4
#define OPVC_STEP_STATE_Q_HOLD 5  /* [6] */
#define OPVC_STEP_STATE_DQ_HOLD 11  /* [6] */
#define OPVC_STEP_STATE_FB_HELD 17  /* [6] */
#define OPVC_STEP_STATE_GAMMA_HAT 23
#define OPVC_STEP_STATE_X_OPT 24
#define OPVC_STEP_STATE_QP_STATUS 25
#define OPVC_STEP_STATE_MSTATE 26  /* [28] */
/* measurement block: double[24] */
#define OPVC_STEP_NMEAS 24
#define OPVC_STEP_MEAS_Q 0  /* [6] */
#define OPVC_STEP_MEAS_DQ 6  /* [6] */
#define OPVC_STEP_MEAS_Q_M 12  /* [6] */
#define OPVC_STEP_MEAS_DQ_M 18  /* [6] */
/* run-time parameters: double[113] */
#define OPVC_STEP_NPAR 113
#define OPVC_STEP_PAR_KQ 0  /* [6] */
#define OPVC_STEP_PAR_KD 6  /* [6] */
#define OPVC_STEP_PAR_ARMATURE 12  /* [6] */
#define OPVC_STEP_PAR_TAU_LO_B 18  /* [6] */
#define OPVC_STEP_PAR_TAU_HI_B 24  /* [6] */
#define OPVC_STEP_PAR_TAU_MIN 30  /* [6] */
#define OPVC_STEP_PAR_TAU_MAX 36  /* [6] */
#define OPVC_STEP_PAR_TAU_PLANT 42  /* [6] */
#define OPVC_STEP_PAR_FRIC_V 48  /* [6] */
#define OPVC_STEP_PAR_FRIC_C 54  /* [6] */
#define OPVC_STEP_PAR_FRIC_VS 60  /* [6] */
#define OPVC_STEP_PAR_FRIC_COMP 66
#define OPVC_STEP_PAR_FRIC_ON 67
#define OPVC_STEP_PAR_FRIC_IN_BOUNDS 68
#define OPVC_STEP_PAR_HALF_ALPHA 69
#define OPVC_STEP_PAR_S_GUARD 70
#define OPVC_STEP_PAR_TERMINAL_STOP 71
#define OPVC_STEP_PAR_DT 72
#define OPVC_STEP_PAR_LEAST_VIOLATION 73
#define OPVC_STEP_PAR_K_GAMMA 74
#define OPVC_STEP_PAR_SDOT_R_MIN 75
#define OPVC_STEP_PAR_GAMMA_MIN 76
#define OPVC_STEP_PAR_END_TOL 77
#define OPVC_STEP_PAR_N_STALL 78
#define OPVC_STEP_PAR_MEAS_IS_TRUE 79
#define OPVC_STEP_PAR_SETTLE 80
#define OPVC_STEP_PAR_MPAR 81  /* [32] */
/* output row: double[54] */
#define OPVC_STEP_NOUT 54
#define OPVC_STEP_OUT_TAU 0  /* [6] */
#define OPVC_STEP_OUT_TAU_APPLIED 6  /* [6] */
#define OPVC_STEP_OUT_Q 12  /* [6] */
#define OPVC_STEP_OUT_S 18
#define OPVC_STEP_OUT_SD 19
#define OPVC_STEP_OUT_SDD 20
#define OPVC_STEP_OUT_U 21
#define OPVC_STEP_OUT_GAMMA 22
#define OPVC_STEP_OUT_GAMMA_HAT 23
#define OPVC_STEP_OUT_X_OPT 24
#define OPVC_STEP_OUT_QP_STATUS 25
#define OPVC_STEP_OUT_LO 26
#define OPVC_STEP_OUT_HI 27
#define OPVC_STEP_OUT_INVERTED 28
#define OPVC_STEP_OUT_INVERTED_RAW 29
#define OPVC_STEP_OUT_FAULT 30
#define OPVC_STEP_OUT_SATURATED 31
#define OPVC_STEP_OUT_S_NEXT 32
#define OPVC_STEP_OUT_SD_NEXT 33
#define OPVC_STEP_OUT_T_STOP 34
#define OPVC_STEP_OUT_EVENT 35
#define OPVC_STEP_OUT_Q_R 36  /* [6] */
#define OPVC_STEP_OUT_DDQ_R 42  /* [6] */
#define OPVC_STEP_OUT_FB 48  /* [6] */
#define OPVC_STEP_EVENT_NONE 0
#define OPVC_STEP_EVENT_END 1
#define OPVC_STEP_EVENT_REST 2
#define OPVC_STEP_EVENT_STALL 3
#define OPVC_STEP_EVENT_DIVERGED 4
#define OPVC_STEP_EVENT_STATE 5
#define OPVC_STEP_EVENT_PLANT 6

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

const char* opvc_step_robust_ur5_formulation_hash(void);
const char* opvc_step_robust_ur5_model_fingerprint(void);
/* tip positions (forward kinematics of the nominal model's tip frame tool0) of n joint
 * configurations: q double[n][NJ] -> p double[n][3]; returns 0 */
int opvc_step_robust_ur5_tip_positions(const double* q, long long n, double* p);
/* sizes[0..5] = NSTATE, NMEAS, NPAR, NOUT, NLOCAL, NJ (a loader checks them) */
void opvc_step_robust_ur5_layout(long long* sizes);

/* robust OPVC (opvc_robust, beyond the paper; M = 45 look-ahead), law computed_torque, N = 5; work: 5390 doubles, 0 ints, 86/28 pointers on the stack */
int opvc_step_robust_ur5_opvc_robust5_ct(const opvc_step_data* d, double* state, const double* meas, double* out);
int opvc_step_robust_ur5_opvc_robust5_ct_row(const opvc_step_loop* L, long long i);
/* robust OPVC (opvc_robust, beyond the paper; M = 45 look-ahead), law experiment, N = 5; work: 5390 doubles, 0 ints, 86/28 pointers on the stack */
int opvc_step_robust_ur5_opvc_robust5_exp(const opvc_step_data* d, double* state, const double* meas, double* out);
int opvc_step_robust_ur5_opvc_robust5_exp_row(const opvc_step_loop* L, long long i);

/* every kernel, for tables of function pointers: X(name, method, law, N) */
#define OPVC_STEP_KERNELS(X) \
  X(opvc_step_robust_ur5_opvc_robust5_ct, opvc_robust, computed_torque, 5) \
  X(opvc_step_robust_ur5_opvc_robust5_exp, opvc_robust, experiment, 5)

typedef int (*opvc_step_fn)(const opvc_step_data* d, double* state, const double* meas, double* out);

#ifdef __cplusplus
} /* extern "C" */
#endif
#endif /* OPVC_OPVC_STEP_ROBUST_UR5_H */
