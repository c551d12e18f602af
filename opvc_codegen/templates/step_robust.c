
/* ------------------------------------------------------------------------------------------
 * opvc_robust: the braking look-ahead grid (template opvc_codegen/templates/step_robust.c).
 * s_j = min(s + j L/M, 1), j = 0..M, and the profile there, exactly as ToppProfile computes it
 * (ToppProfile._locate: the arithmetic cell index on a uniform grid, else bisection; s_dot_sq,
 * scalable_torque, gravity, gamma1, gamma2: linear interpolation of the node + midpoint tables).
 * ---------------------------------------------------------------------------------------- */
static void opvc_step_lookahead(const opvc_step_data* d, double s, int M, double* sk, double* b,
                                double* A, double* G, double* G1, double* G2) {
  const int nj = OPVC_STEP_NJ;
  const long long K = d->prof_n - 1;
  const double s0 = d->prof_s[0], s1 = d->prof_s[K];
  int j, jj;
  for (j = 0; j <= M; ++j) {
    double x = s + (double)j * d->look_step, ss, w, a, bq;
    long long k, i;
    const double *L, *P;
    if (x > 1.0) x = 1.0;                      /* np.minimum(s + kf, 1) */
    sk[j] = x;
    ss = opvc_step_clamp(x, s0, s1);
    if (d->prof_uniform) {
      double xr = (ss - s0) * d->prof_inv_h, x2;
      k = (long long)xr;
      if (k > K - 1) k = K - 1;
      x2 = 2.0 * xr;
      i = (long long)x2;
      if (i > 2 * K - 1) i = 2 * K - 1;
      w = x2 - (double)i;
    } else {
      k = opvc_step_locate(d->prof_s, d->prof_n, ss, K - 1);
      i = opvc_step_locate(d->cell_s, d->cell_n + 1, ss, d->cell_n - 1);
      w = (ss - d->cell_s[i]) / (d->cell_s[i + 1] - d->cell_s[i]);
    }
    a = d->prof_a[k];
    bq = d->prof_b[k] + 2.0 * a * (ss - d->prof_s[k]);
    if (!(bq >= 0.0)) bq = (bq != bq) ? bq : 0.0; /* np.maximum(., 0) */
    b[j] = bq;
    L = d->cell_L + i * OPVC_STEP_NL_CELL;
    P = d->cell_P + i * OPVC_STEP_NP_CELL;
    for (jj = 0; jj < nj; ++jj) {
      double g1 = L[jj] + w * L[nj + jj], g2 = L[2 * nj + jj] + w * L[3 * nj + jj];
      G1[j * nj + jj] = g1;
      G2[j * nj + jj] = g2;
      A[j * nj + jj] = g1 * a + g2 * bq;
      G[j * nj + jj] = P[3 * nj + jj] + w * P[4 * nj + jj];
    }
  }
}
