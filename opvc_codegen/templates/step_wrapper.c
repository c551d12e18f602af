
/* @KERNEL@ (template opvc_codegen/templates/step_wrapper.c): lookups, then the CasADi kernel */
CASADI_SYMBOL_EXPORT int @KERNEL@(const opvc_step_data* d, double* state, const double* meas, double* out) {
  const casadi_real* arg[@SZ_ARG@ + 1];
  casadi_real* res[@SZ_RES@ + 1];
  casadi_int iw[@SZ_IW@ + 1];
  casadi_real work[@SZ_W@ + 1];
  double local[OPVC_STEP_NLOCAL], next[OPVC_STEP_NSTATE];
  int i;
#if @HORIZON@
  double hw[2 * @N@];
  const double* P[@N@];
  const double* B[@N@];
#endif
#if @LOOKAHEAD@
  /* opvc_robust's braking look-ahead on M + 1 grid points (opvc_step_lookahead) */
  double sk[@M@ + 1], b[@M@ + 1], A[(@M@ + 1) * OPVC_STEP_NJ], G[(@M@ + 1) * OPVC_STEP_NJ];
  double G1[(@M@ + 1) * OPVC_STEP_NJ], G2[(@M@ + 1) * OPVC_STEP_NJ];
#endif
  if (!opvc_step_plant_ok(meas)) {
    out[OPVC_STEP_OUT_EVENT] = OPVC_STEP_EVENT_PLANT;
    return OPVC_STEP_EVENT_PLANT;
  }
  opvc_step_local(d, state[OPVC_STEP_STATE_S], local);
  arg[0] = state; arg[1] = meas; arg[2] = local; arg[3] = d->par;
#if @HORIZON@
  opvc_step_horizon(d, state[OPVC_STEP_STATE_S], @N@, hw, P, B);
  arg[4] = hw;
  for (i = 0; i < @N@; ++i) arg[5 + i] = P[i];
#endif
#if @HORIZON@ && !@LOOKAHEAD@
  for (i = 0; i < @N@; ++i) arg[5 + @N@ + i] = B[i];
#endif
#if @LOOKAHEAD@
  opvc_step_lookahead(d, state[OPVC_STEP_STATE_S], @M@, sk, b, A, G, G1, G2);
  arg[5 + @N@] = sk; arg[6 + @N@] = b; arg[7 + @N@] = A; arg[8 + @N@] = G; arg[9 + @N@] = G1;
  arg[10 + @N@] = G2; arg[11 + @N@] = d->mask;
#endif
  res[0] = next; res[1] = out;
  if (@KERNEL@_kernel(arg, res, iw, work, 0) != 0) return -1;
  for (i = 0; i < OPVC_STEP_NSTATE; ++i) state[i] = next[i];
  return (int) out[OPVC_STEP_OUT_EVENT];
}

/* loop entry: the output row i of a caller's trace, and the applied torque into L->cmd */
CASADI_SYMBOL_EXPORT int @KERNEL@_row(const opvc_step_loop* L, long long i) {
  double* row = L->trace + i * OPVC_STEP_NOUT;
  int ev = @KERNEL@(L->d, L->state, L->meas, row), j;
  for (j = 0; j < OPVC_STEP_NJ; ++j) L->cmd[j] = row[OPVC_STEP_OUT_TAU_APPLIED + j];
  return ev;
}
