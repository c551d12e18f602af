/* The compiled 1 kHz control step in a real-time-style loop (hand-written, not generated).
 *
 * Runs the step named in a table file (opvc_runtime.step_engine.export_tables; see README.md)
 * against a stand-in plant: per joint the double integrator q'' = q''_r + dv, which is exactly
 * what the computed-torque law (18) achieves on a robot equal to its model (the error dynamics
 * dq'' + D dq' + K dq = 0). The torque tau the step returns is what a real loop would send
 * (README.md: where libfranka's torque callback calls the step).
 *
 * Build (from generated/):
 *   cc -O2 -std=c99 -I. example/opvc_step_example.c opvc_step_panda_ct.c -lm -o opvc_step_example
 * (or link the shared library the Python side built). Never add -ffast-math.
 *
 * Prints "steps=<n> t=<steps*dt> event=<name> inversions=<k> saturated=<k> max_track_err=<rad>",
 * "s_final=<s> q_final=<7 numbers>" (%.17g) and the formulation hash.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "opvc_step_tables.h"

#define NJ OPVC_STEP_NJ

int main(int argc, char** argv) {
  opvc_step_tables T;
  opvc_step_fn step;
  double state[OPVC_STEP_NSTATE], meas[OPVC_STEP_NMEAS], out[OPVC_STEP_NOUT];
  double q[NJ], dq[NJ], dt, t_end = 0.0, max_err = 0.0;
  (void)t_end;
  long i, n_max = 60000, inversions = 0, saturated = 0;
  int j, ev = 0, rc;
  const char* ev_name = "none";
  if (argc < 2) { fprintf(stderr, "usage: %s TABLES.bin [max_steps]\n", argv[0]); return 2; }
  if (argc > 2) n_max = atol(argv[2]);
  rc = opvc_step_tables_read(argv[1], &T);
  if (rc) { fprintf(stderr, "cannot read %s (error %d)\n", argv[1], rc); return 2; }
  step = opvc_step_find(T.kernel);
  if (!step || strstr(T.kernel, "_ct") == 0) {
    fprintf(stderr, "%s: need a computed-torque (18) kernel for this stand-in plant\n", T.kernel);
    return 2;
  }
  dt = T.d.par[OPVC_STEP_PAR_DT];
  /* start at rest on the path: q = f(0) (held in the start state), dq = 0 */
  memcpy(state, T.state0, sizeof(state));
  for (j = 0; j < NJ; ++j) { q[j] = state[OPVC_STEP_STATE_Q_HOLD + j]; dq[j] = 0.0; }

  for (i = 0; i < n_max; ++i) {
    /* ---- this is the body of a 1 kHz torque callback ---------------------------------- */
    memcpy(meas, q, sizeof(q));                  /* plant state (exact measurement here) */
    memcpy(meas + NJ, dq, sizeof(dq));
    memcpy(meas + 2 * NJ, q, sizeof(q));         /* q_m, dq_m: NaN would mean "lost" */
    memcpy(meas + 3 * NJ, dq, sizeof(dq));
    ev = step(&T.d, state, meas, out);           /* tau = out + OPVC_STEP_OUT_TAU */
    /* ------------------------------------------------------------------------------------ */
    if (ev == OPVC_STEP_EVENT_DIVERGED || ev == OPVC_STEP_EVENT_PLANT || ev < 0) { ev_name = "diverged"; break; }
    inversions += out[OPVC_STEP_OUT_INVERTED] != 0.0;
    saturated += out[OPVC_STEP_OUT_SATURATED] != 0.0;
    for (j = 0; j < NJ; ++j) {
      double e = fabs(out[OPVC_STEP_OUT_Q_R + j] - q[j]);
      double a = out[OPVC_STEP_OUT_DDQ_R + j] + out[OPVC_STEP_OUT_FB + j]; /* stand-in plant */
      if (e > max_err) max_err = e;
      dq[j] += dt * a;                           /* semi-implicit Euler, like DART */
      q[j] += dt * dq[j];
    }
    if (ev) {
      t_end = (i + 1) * dt;
      ev_name = ev == OPVC_STEP_EVENT_END ? "end" : ev == OPVC_STEP_EVENT_REST ? "rest"
              : ev == OPVC_STEP_EVENT_STALL ? "stall" : "state";
      ++i;
      break;
    }
  }
  if (!ev) t_end = i * dt;
  printf("steps=%ld t=%.6f event=%s inversions=%ld saturated=%ld max_track_err=%.3e\n", i, t_end,
         ev_name, inversions, saturated, max_err);
  printf("s_final=%.17g q_final=", state[OPVC_STEP_STATE_S]);
  for (j = 0; j < NJ; ++j) printf("%.17g%s", q[j], j + 1 < NJ ? " " : "\n");
  if (strcmp(OPVC_STEP_FORMULATION_HASH(), OPVC_STEP_HASH) != 0) return 3;
  printf("formulation %s\n", OPVC_STEP_FORMULATION_HASH());
  opvc_step_tables_free(&T);
  return 0;
}
