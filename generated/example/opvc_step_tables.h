/* Reader of the step table file written by opvc_runtime.step_engine.export_tables (hand-written,
 * not generated). Setup time only: it allocates the tables once; the 1 kHz step never allocates.
 *
 * The step header: OPVC_STEP_HEADER (default "opvc_step_panda_ct.h", the Panda's paper methods under law (18);
 * -DOPVC_STEP_HEADER='"opvc_step_robust_panda.h"' for opvc_robust's).
 *
 * File layout (little-endian):
 *   char[8]    "OPVCSTP2"
 *   int64[10]  path_n, prof_n, cell_n, n_regions, N, NSTATE, NPAR, NOUT, M (opvc_robust's
 *              look-ahead grid, 0 for the other methods), prof_uniform
 *   char[64]   kernel name (NUL-padded), e.g. "opvc_step_panda_opvc5_ct"
 *   double[5]  w_low, w_high, delta_step, prof_inv_h, look_step
 *   double[]   path_s[path_n], path_coef[(path_n-1)*6*NJ], prof_s[prof_n], prof_b[prof_n],
 *              prof_a[prof_n-1], cell_s[cell_n+1], cell_P[cell_n*NP_CELL], cell_B[cell_n*NB_CELL],
 *              regions[2*n_regions], par[NPAR], and if M > 0 cell_L[cell_n*NL_CELL],
 *              mask[N*(M+1)]; then state[NSTATE] (the start state)
 */
#ifndef OPVC_STEP_TABLES_H
#define OPVC_STEP_TABLES_H
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef OPVC_STEP_HEADER
#define OPVC_STEP_HEADER "opvc_step_panda_ct.h"
#endif
#include OPVC_STEP_HEADER

#define OPVC_STEP_TABLE_BLOCKS 12

typedef struct {
  opvc_step_data d;            /* points into blocks[] */
  char kernel[64];
  long long N, M;
  double state0[OPVC_STEP_NSTATE];
  double* blocks[OPVC_STEP_TABLE_BLOCKS];
} opvc_step_tables;

static void opvc_step_tables_free(opvc_step_tables* T) {
  int i;
  for (i = 0; i < OPVC_STEP_TABLE_BLOCKS; ++i) { free(T->blocks[i]); T->blocks[i] = 0; }
}

/* 0 on success; 1 cannot open, 2 not a table file, 3 layout differs from this header, 4 short */
static int opvc_step_tables_read(const char* path, opvc_step_tables* T) {
  char magic[8];
  long long h[10], sizes[OPVC_STEP_TABLE_BLOCKS];
  double w[5];
  int i, nb, rc = 0;
  FILE* f = fopen(path, "rb");
  memset(T, 0, sizeof(*T));
  if (!f) return 1;
  if (fread(magic, 1, 8, f) != 8 || memcmp(magic, "OPVCSTP2", 8) != 0) { fclose(f); return 2; }
  if (fread(h, sizeof(long long), 10, f) != 10 || fread(T->kernel, 1, 64, f) != 64 ||
      fread(w, sizeof(double), 5, f) != 5) { fclose(f); return 4; }
  if (h[5] != OPVC_STEP_NSTATE || h[6] != OPVC_STEP_NPAR || h[7] != OPVC_STEP_NOUT) { fclose(f); return 3; }
  T->kernel[63] = 0;
  T->N = h[4];
  T->M = h[8];
  sizes[0] = h[0]; sizes[1] = (h[0] - 1) * 6 * OPVC_STEP_NJ; sizes[2] = h[1]; sizes[3] = h[1];
  sizes[4] = h[1] - 1; sizes[5] = h[2] + 1; sizes[6] = h[2] * OPVC_STEP_NP_CELL;
  sizes[7] = h[2] * OPVC_STEP_NB_CELL; sizes[8] = 2 * h[3]; sizes[9] = OPVC_STEP_NPAR;
  sizes[10] = h[2] * OPVC_STEP_NL_CELL; sizes[11] = h[4] * (h[8] + 1);
  nb = h[8] > 0 ? 12 : 10;
  for (i = 0; i < nb && rc == 0; ++i) {
    T->blocks[i] = (double*)malloc(sizeof(double) * (size_t)(sizes[i] > 0 ? sizes[i] : 1));
    if (!T->blocks[i] || fread(T->blocks[i], sizeof(double), (size_t)sizes[i], f) != (size_t)sizes[i]) rc = 4;
  }
  if (rc == 0 && fread(T->state0, sizeof(double), OPVC_STEP_NSTATE, f) != OPVC_STEP_NSTATE) rc = 4;
  fclose(f);
  if (rc) { opvc_step_tables_free(T); return rc; }
  T->d.path_n = h[0]; T->d.path_s = T->blocks[0]; T->d.path_coef = T->blocks[1];
  T->d.prof_n = h[1]; T->d.prof_s = T->blocks[2]; T->d.prof_b = T->blocks[3]; T->d.prof_a = T->blocks[4];
  T->d.cell_n = h[2]; T->d.cell_s = T->blocks[5]; T->d.cell_P = T->blocks[6]; T->d.cell_B = T->blocks[7];
  T->d.n_regions = h[3]; T->d.regions = T->blocks[8];
  T->d.w_low = w[0]; T->d.w_high = w[1]; T->d.delta_step = w[2];
  T->d.par = T->blocks[9];
  T->d.cell_L = T->blocks[10]; T->d.mask = T->blocks[11];
  T->d.prof_uniform = h[9]; T->d.prof_inv_h = w[3]; T->d.look_step = w[4];
  return 0;
}

/* the kernel named in the file, or NULL */
static opvc_step_fn opvc_step_find(const char* name) {
#define OPVC_STEP_FIND_(fn, method, law, N) if (strcmp(name, #fn) == 0) return fn;
  OPVC_STEP_KERNELS(OPVC_STEP_FIND_)
#undef OPVC_STEP_FIND_
  return 0;
}
#endif /* OPVC_STEP_TABLES_H */
