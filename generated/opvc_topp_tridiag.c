/* opvc_topp_tridiag: opvc formulation hash 5bd3c47b4281eaf560bcef0106200d0a0aa78b4fea9ab1cfeeb3b267b552a0dc (regenerate with `opvc codegen`) */
/* How to prefix internal symbols */
#ifdef CASADI_CODEGEN_PREFIX
  #define CASADI_NAMESPACE_CONCAT(NS, ID) _CASADI_NAMESPACE_CONCAT(NS, ID)
  #define _CASADI_NAMESPACE_CONCAT(NS, ID) NS ## ID
  #define CASADI_PREFIX(ID) CASADI_NAMESPACE_CONCAT(CODEGEN_PREFIX, ID)
#else
  #define CASADI_PREFIX(ID) opvc_topp_tridiag_ ## ID
#endif

#include <math.h>

#ifndef casadi_real
#define casadi_real double
#endif

#ifndef casadi_int
#define casadi_int long long int
#endif

/* Add prefix to internal symbols */
#define casadi_f0 CASADI_PREFIX(f0)
#define casadi_f1 CASADI_PREFIX(f1)
#define casadi_s0 CASADI_PREFIX(s0)
#define casadi_sq CASADI_PREFIX(sq)

/* Symbol visibility in DLLs */
#ifndef CASADI_SYMBOL_EXPORT
  #if defined(_WIN32) || defined(__WIN32__) || defined(__CYGWIN__)
    #if defined(STATIC_LINKED)
      #define CASADI_SYMBOL_EXPORT
    #else
      #define CASADI_SYMBOL_EXPORT __declspec(dllexport)
    #endif
  #elif defined(__GNUC__) && defined(GCC_HASCLASSVISIBILITY)
    #define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))
  #else
    #define CASADI_SYMBOL_EXPORT
  #endif
#endif

casadi_real casadi_sq(casadi_real x) { return x*x;}

/* Configuration this file was compiled with */
CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_casadi_version(int* major, int* minor, int* patch) {
  *major = 3;
  *minor = 8;
  *patch = 2;
}
CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_casadi_int_size(void) { return (int) sizeof(casadi_int); }
CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_casadi_real_size(void) { return (int) sizeof(casadi_real); }

static const casadi_int casadi_s0[3] = {1, 1, 1};

/* opvc_topp_tridiag_rows:(ds,p,q,r,lo,hi)->(a_u,b_u,c_u,a_l,b_l,c_l) */
static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  casadi_real a0, a1, a2, a3, a4, a5, a6, a7;
  a0=5.0000000000000000e-01;
  a1=arg[2]? arg[2][0] : 0;
  a2=(a0*a1);
  a3=arg[1]? arg[1][0] : 0;
  a4=arg[0]? arg[0][0] : 0;
  a4=(2.*a4);
  a5=(a3/a4);
  a2=(a2-a5);
  a5=arg[5]? arg[5][0] : 0;
  a6=arg[4]? arg[4][0] : 0;
  a7=(a5-a6);
  a7=(a0*a7);
  a2=(a2/a7);
  if (res[0]!=0) res[0][0]=a2;
  a3=(a3/a4);
  a1=(a0*a1);
  a3=(a3+a1);
  a3=(a3/a7);
  if (res[1]!=0) res[1][0]=a3;
  a1=1.;
  a4=arg[3]? arg[3][0] : 0;
  a5=(a5+a6);
  a0=(a0*a5);
  a4=(a4-a0);
  a4=(a4/a7);
  a7=(a1-a4);
  if (res[2]!=0) res[2][0]=a7;
  a2=(-a2);
  if (res[3]!=0) res[3][0]=a2;
  a3=(-a3);
  if (res[4]!=0) res[4][0]=a3;
  a1=(a1+a4);
  if (res[5]!=0) res[5][0]=a1;
  return 0;
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_rows(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem){
  return casadi_f0(arg, res, iw, w, mem);
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_rows_checkout(void) {
  return 0;
}

CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_rows_release(int mem) {
}

CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_rows_incref(void) {
}

CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_rows_decref(void) {
}

CASADI_SYMBOL_EXPORT casadi_int opvc_topp_tridiag_rows_n_in(void) { return 6;}

CASADI_SYMBOL_EXPORT casadi_int opvc_topp_tridiag_rows_n_out(void) { return 6;}

CASADI_SYMBOL_EXPORT casadi_real opvc_topp_tridiag_rows_default_in(casadi_int i) {
  switch (i) {
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const char* opvc_topp_tridiag_rows_name_in(casadi_int i) {
  switch (i) {
    case 0: return "ds";
    case 1: return "p";
    case 2: return "q";
    case 3: return "r";
    case 4: return "lo";
    case 5: return "hi";
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const char* opvc_topp_tridiag_rows_name_out(casadi_int i) {
  switch (i) {
    case 0: return "a_u";
    case 1: return "b_u";
    case 2: return "c_u";
    case 3: return "a_l";
    case 4: return "b_l";
    case 5: return "c_l";
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const casadi_int* opvc_topp_tridiag_rows_sparsity_in(casadi_int i) {
  switch (i) {
    case 0: return casadi_s0;
    case 1: return casadi_s0;
    case 2: return casadi_s0;
    case 3: return casadi_s0;
    case 4: return casadi_s0;
    case 5: return casadi_s0;
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const casadi_int* opvc_topp_tridiag_rows_sparsity_out(casadi_int i) {
  switch (i) {
    case 0: return casadi_s0;
    case 1: return casadi_s0;
    case 2: return casadi_s0;
    case 3: return casadi_s0;
    case 4: return casadi_s0;
    case 5: return casadi_s0;
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_rows_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {
  if (sz_arg) *sz_arg = 6;
  if (sz_res) *sz_res = 6;
  if (sz_iw) *sz_iw = 0;
  if (sz_w) *sz_w = 0;
  return 0;
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_rows_work_bytes(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {
  if (sz_arg) *sz_arg = 6*sizeof(const casadi_real*);
  if (sz_res) *sz_res = 6*sizeof(casadi_real*);
  if (sz_iw) *sz_iw = 0*sizeof(casadi_int);
  if (sz_w) *sz_w = 0*sizeof(casadi_real);
  return 0;
}

/* opvc_topp_tridiag_stage:(iS,iu,iv,ds)->(f,fx,fy,fxx,fxy,fyy) */
static int casadi_f1(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  casadi_real a0, a1, a2, a3, a4, a5, a6, a7;
  a0=arg[3]? arg[3][0] : 0;
  a1=(2.*a0);
  a2=arg[0]? arg[0][0] : 0;
  a1=(a1*a2);
  if (res[0]!=0) res[0][0]=a1;
  a1=casadi_sq(a2);
  a3=(a0*a1);
  a4=arg[1]? arg[1][0] : 0;
  a3=(a3*a4);
  a3=(-a3);
  if (res[1]!=0) res[1][0]=a3;
  a3=(a0*a1);
  a5=arg[2]? arg[2][0] : 0;
  a3=(a3*a5);
  a3=(-a3);
  if (res[2]!=0) res[2][0]=a3;
  a3=(a0*a1);
  a3=(a3*a4);
  a3=(a3*a4);
  a6=5.0000000000000000e-01;
  a7=(a6*a4);
  a7=(a2+a7);
  a3=(a3*a7);
  if (res[3]!=0) res[3][0]=a3;
  a3=(a0*a1);
  a3=(a3*a2);
  a3=(a3*a4);
  a3=(a3*a5);
  if (res[4]!=0) res[4][0]=a3;
  a0=(a0*a1);
  a0=(a0*a5);
  a0=(a0*a5);
  a6=(a6*a5);
  a2=(a2+a6);
  a0=(a0*a2);
  if (res[5]!=0) res[5][0]=a0;
  return 0;
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_stage(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem){
  return casadi_f1(arg, res, iw, w, mem);
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_stage_checkout(void) {
  return 0;
}

CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_stage_release(int mem) {
}

CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_stage_incref(void) {
}

CASADI_SYMBOL_EXPORT void opvc_topp_tridiag_stage_decref(void) {
}

CASADI_SYMBOL_EXPORT casadi_int opvc_topp_tridiag_stage_n_in(void) { return 4;}

CASADI_SYMBOL_EXPORT casadi_int opvc_topp_tridiag_stage_n_out(void) { return 6;}

CASADI_SYMBOL_EXPORT casadi_real opvc_topp_tridiag_stage_default_in(casadi_int i) {
  switch (i) {
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const char* opvc_topp_tridiag_stage_name_in(casadi_int i) {
  switch (i) {
    case 0: return "iS";
    case 1: return "iu";
    case 2: return "iv";
    case 3: return "ds";
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const char* opvc_topp_tridiag_stage_name_out(casadi_int i) {
  switch (i) {
    case 0: return "f";
    case 1: return "fx";
    case 2: return "fy";
    case 3: return "fxx";
    case 4: return "fxy";
    case 5: return "fyy";
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const casadi_int* opvc_topp_tridiag_stage_sparsity_in(casadi_int i) {
  switch (i) {
    case 0: return casadi_s0;
    case 1: return casadi_s0;
    case 2: return casadi_s0;
    case 3: return casadi_s0;
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const casadi_int* opvc_topp_tridiag_stage_sparsity_out(casadi_int i) {
  switch (i) {
    case 0: return casadi_s0;
    case 1: return casadi_s0;
    case 2: return casadi_s0;
    case 3: return casadi_s0;
    case 4: return casadi_s0;
    case 5: return casadi_s0;
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_stage_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {
  if (sz_arg) *sz_arg = 4;
  if (sz_res) *sz_res = 6;
  if (sz_iw) *sz_iw = 0;
  if (sz_w) *sz_w = 0;
  return 0;
}

CASADI_SYMBOL_EXPORT int opvc_topp_tridiag_stage_work_bytes(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {
  if (sz_arg) *sz_arg = 4*sizeof(const casadi_real*);
  if (sz_res) *sz_res = 6*sizeof(casadi_real*);
  if (sz_iw) *sz_iw = 0*sizeof(casadi_int);
  if (sz_w) *sz_w = 0*sizeof(casadi_real);
  return 0;
}



/* ---- opvc tridiagonal TOPP solver (template opvc_codegen/templates/topp_tridiag.c) ----------------
 * The discretised TOPP (23)-(27), Δv = 0, of opvc_codegen.topp in b = ṡ² at the nodes, from a start
 * node i0 with b_{i0} = b0 given and b_K = 0. Interval k couples b_k and b_{k+1} only: every torque
 * and joint-acceleration row is  A b_k + B b_{k+1} <= C  (coefficients from the CasADi function
 * opvc_topp_tridiag_rows, normalised by the limit's half-range), the velocity bound is 0 <= b_k <= bmax_k and the
 * objective sum_k 2 Δs_k/(sqrt(b_k) + sqrt(b_{k+1})) is a sum of stage terms (opvc_topp_tridiag_stage: value,
 * gradient and Hessian). So the Newton system of a primal-dual interior point method is
 * tridiagonal: O(K m) per iteration.
 *
 * 1. Backward pass over the controllable sets [L_k, U_k] (two-variable LPs, Seidel's incremental
 *    algorithm; TOPP-RA's sets in b): the start is feasible iff L_{i0} <= b0 <= U_{i0}.
 * 2. Forward pass inside the sets: a strictly interior start (or, infeasible, the maximum-braking
 *    profile: at each interval the least b_{k+1} the rows allow).
 * 3. Rows that cannot be active on the box of the sets (in (a, b̄) coordinates) are screened out;
 *    the box itself (b_k <= U_k enlarged, never above bmax_k) is kept, so the feasible set is
 *    unchanged.
 * 4. Mehrotra predictor-corrector on the tridiagonal system (LDLᵀ, Thomas).
 * All memory lives in the workspace made by opvc_topp_tridiag_create(K, n): a solve allocates nothing.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#ifdef TD_DEBUG
#include <stdio.h>
#endif

const char* opvc_topp_tridiag_formulation_hash(void) { return "5bd3c47b4281eaf560bcef0106200d0a0aa78b4fea9ab1cfeeb3b267b552a0dc"; }

#define TD_OPTIMAL 0
#define TD_INFEASIBLE_START 1
#define TD_INFEASIBLE_PATH 2
#define TD_MAX_ITER 3
#define TD_BAD_INPUT 4
#ifndef TD_RHO
#define TD_RHO 0.85
#endif
#ifndef TD_RES_TOL
#define TD_RES_TOL 1e-9
#endif
#ifndef TD_GAP_TOL
#define TD_GAP_TOL 1e-10
#endif
#ifndef TD_WARM_THETA
#define TD_WARM_THETA 2e-2
#endif
#ifndef TD_WARM_MU0
#define TD_WARM_MU0 1e-6
#endif
#ifndef TD_TAU_MIN
#define TD_TAU_MIN 0.99
#endif
#ifndef TD_TAU_MAX
#define TD_TAU_MAX 0.9999
#endif
#ifndef TD_MU0
#define TD_MU0 3e-1
#endif

typedef struct {
  int K, n, m;                 /* intervals, joints, rows per interval (4n) */
  int have_grid, have_prev, prev_i0; /* prev_i0: the start node of the previous solution */
  double *s, *ds, *bmax;       /* K+1, K, K+1 */
  double *A, *B, *C;           /* K*m row coefficients (row r of interval k at k*m + r) */
  int *mk, *rid;               /* K+1, K*m: the rows that can be active in the velocity box, those
                                * of interval k at mk[k] .. mk[k+1]-1 of rid (their row r) and the
                                * next seven, contiguous (the passes of a solve stream them) */
  double *As, *Bs, *Cs;        /* K*m those rows' coefficients */
  double *Cr;                  /* K*m right-hand sides after folding fixed nodes / relaxing */
  double *Aa, *Ab;             /* K*m those rows in (a, b̄) coordinates (screening) */
  double *AaF, *AbF, *iBF, *iAaF; /* K*m every row's Aa, Ab, 1/B, 1/Aa, not compacted (set_model
                                * keeps the acceleration rows' as they are) */
  double *iB, *iAa;            /* K*m 1/B and 1/Aa (0 where B, Aa = 0) */
  double *Aw, *Bw;             /* the active rows of the current solve, compacted, and Cr */
  int *ro;                     /* K+1 the active rows of interval k are ro[k] .. ro[k+1]-1 */
  int *ri;                     /* K*m the row (k*m + r) of each active row */
  double *lamp, *lmlp, *lmup;  /* the previous solution's duals: K*m rows (0 if screened), K+1 bounds */
  double *L, *U, *up;          /* K+1 controllable sets, upper box */
  double *b, *bprev;           /* K+1 iterate, previous solution */
  double *lam, *sl, *dsa, *dla, *isl;      /* active rows: duals, slacks, steps, 1/s */
  /* K+1 bounds 0 <= b_k <= up_k: duals, slacks, 1/slacks, steps */
  double *lml, *lmu, *sll, *slu, *isll, *islu, *dll, *dlu, *dsla, *dsua, *dlla, *dlua;
  double *dx, *gr, *ldl_d, *ldl_l;  /* K+1 tridiagonal system */
  double info_T, info_gap;
  int info_iter;
} opvc_topp_tridiag_ws;

static double* td_alloc(size_t n, int* ok) {
  double* p = (double*)calloc(n ? n : 1, sizeof(double));
  if (!p) *ok = 0;
  return p;
}

void opvc_topp_tridiag_free(void* wv) {
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)wv;
  if (!w) return;
  double** ps[] = {&w->s, &w->ds, &w->bmax, &w->A, &w->B, &w->C, &w->Cr, &w->Aa, &w->Ab, &w->iB, &w->iAa, &w->Aw, &w->Bw, &w->L,
                   &w->U, &w->up, &w->b, &w->bprev, &w->lam, &w->sl, &w->dsa, &w->dla,
                   &w->isl, &w->lml, &w->lmu, &w->sll, &w->slu, &w->isll, &w->islu, &w->dll, &w->dlu,
                   &w->dsla, &w->dsua, &w->dlla, &w->dlua, &w->dx,
                   &w->gr, &w->ldl_d, &w->ldl_l, &w->lamp, &w->lmlp, &w->lmup, &w->As, &w->Bs, &w->Cs,
                   &w->AaF, &w->AbF, &w->iBF, &w->iAaF};
  for (size_t i = 0; i < sizeof(ps) / sizeof(ps[0]); ++i) free(*ps[i]);
  free(w->ro); free(w->ri); free(w->mk); free(w->rid);
  free(w);
}

/* The workspace for K intervals and n joints (NULL on allocation failure or bad sizes). */
void* opvc_topp_tridiag_create(int K, int n) {
  if (K < 2 || n < 1) return NULL;
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)calloc(1, sizeof(opvc_topp_tridiag_ws));
  if (!w) return NULL;
  int ok = 1;
  size_t K1 = (size_t)K + 1, Km = (size_t)K * 4 * (size_t)n;
  w->K = K; w->n = n; w->m = 4 * n;
  w->s = td_alloc(K1, &ok); w->ds = td_alloc(K, &ok); w->bmax = td_alloc(K1, &ok);
  w->A = td_alloc(Km, &ok); w->B = td_alloc(Km, &ok); w->C = td_alloc(Km, &ok);
  w->Cr = td_alloc(Km, &ok); w->Aa = td_alloc(Km, &ok); w->Ab = td_alloc(Km, &ok);
  w->Aw = td_alloc(Km, &ok); w->Bw = td_alloc(Km, &ok);
  w->iB = td_alloc(Km, &ok); w->iAa = td_alloc(Km, &ok);
  w->L = td_alloc(K1, &ok); w->U = td_alloc(K1, &ok); w->up = td_alloc(K1, &ok);
  w->b = td_alloc(K1, &ok); w->bprev = td_alloc(K1, &ok);
  w->lam = td_alloc(Km, &ok); w->sl = td_alloc(Km, &ok);
  w->dsa = td_alloc(Km, &ok); w->dla = td_alloc(Km, &ok); w->isl = td_alloc(Km, &ok);
  w->lamp = td_alloc(Km, &ok); w->lmlp = td_alloc(K1, &ok); w->lmup = td_alloc(K1, &ok);
  double** nodes[] = {&w->lml, &w->lmu, &w->sll, &w->slu, &w->isll, &w->islu, &w->dll, &w->dlu,
                      &w->dsla, &w->dsua, &w->dlla, &w->dlua, &w->dx, &w->gr, &w->ldl_d, &w->ldl_l};
  for (size_t i = 0; i < sizeof(nodes) / sizeof(nodes[0]); ++i) *nodes[i] = td_alloc(K1, &ok);
  w->ro = (int*)calloc(K1, sizeof(int));
  w->ri = (int*)calloc(Km, sizeof(int));
  w->mk = (int*)calloc(K1, sizeof(int));
  w->rid = (int*)calloc(Km, sizeof(int));
  w->As = td_alloc(Km, &ok); w->Bs = td_alloc(Km, &ok); w->Cs = td_alloc(Km, &ok);
  w->AaF = td_alloc(Km, &ok); w->AbF = td_alloc(Km, &ok); w->iBF = td_alloc(Km, &ok); w->iAaF = td_alloc(Km, &ok);
  if (!w->ro || !w->ri || !w->mk || !w->rid) ok = 0;
  if (!ok) { opvc_topp_tridiag_free(w); return NULL; }
  return w;
}

int opvc_topp_tridiag_sizes(void* wv, int* K, int* n) {
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)wv;
  *K = w->K; *n = w->n;
  return 0;
}

/* The range [*alo, *ahi] of a = (b_{k+1} - b_k)/(2Δs) on the box b_k ∈ [xl, xu], b_{k+1} ∈ [0, yu],
 * tightened by the rows Aa a + Ab b̄ <= C (each over b̄ ∈ [0, bh], bh = (xu + yu)/2). */
static void td_arange(const double* Aa, const double* Ab, const double* C, const double* iAa, int m,
                      double ds, double xl, double xu, double yu, double* alo, double* ahi) {
  const double bh = 0.5 * (xu + yu);
  double lo = -xu / (2 * ds), hi = (yu - xl) / (2 * ds);
  for (int r = 0; r < m; ++r) {
    const double v = (C[r] - (Ab[r] < 0 ? Ab[r] * bh : 0.0)) * iAa[r];
    if (Aa[r] > 0) { if (v < hi) hi = v; }
    else if (Aa[r] < 0) { if (v > lo) lo = v; }
  }
  *alo = lo; *ahi = hi;
}

/* A row that holds with margin on the whole box (a ∈ [alo, ahi], b̄ ∈ [0, bh]) cannot be active
 * in it. (The row defining a bound of a reaches that bound on the box: it is never dropped.) */
static int td_inactive(double Aa, double Ab, double C, double alo, double ahi, double bh) {
  const double mx = (Aa > 0 ? Aa * ahi : Aa * alo) + (Ab > 0 ? Ab * bh : 0.0);
  return mx < C - 1e-6 * (fabs(C) + 1.0);
}

/* The rows of interval k (ds = s_{k+1} - s_k set) from the torque model m, c, g and, unless
 * dq == NULL (then the joint-acceleration rows of the last set_grid are kept), the acceleration
 * model dq, ddq (K x n, row-major), the limits (n each); then the rows that can be active in the
 * velocity box, compacted after the *pk kept so far. Returns 0, or TD_BAD_INPUT. */
static int td_interval(opvc_topp_tridiag_ws* w, int k, const double* m, const double* c, const double* g,
                       const double* dq, const double* ddq, const double* tau_max,
                       const double* tau_min, const double* ddq_max, const double* ddq_min,
                       size_t* pk) {
  const int n = w->n, M = w->m;
  const double ds = w->ds[k];
  const double* bmax = w->bmax;
  casadi_real res_[6];
  casadi_real* res[6];
  const casadi_real* arg[6];
  casadi_real wk[8 + 1];
  casadi_int iw[0 + 1];
  for (int i = 0; i < 6; ++i) res[i] = res_ + i;
  for (int j = 0; j < n; ++j) {
    for (int kind = 0; kind < 2; ++kind) {
      /* rows 4j + 2 kind + {0: upper, 1: lower} */
      size_t r0 = (size_t)k * M + 4 * j + 2 * kind;
      if (kind == 0 || dq != NULL) {
        size_t q = (size_t)k * n + j;
        double p_ = kind ? dq[q] : m[q], q_ = kind ? ddq[q] : c[q], r_ = kind ? 0.0 : g[q];
        double lo = kind ? ddq_min[j] : tau_min[j], hi = kind ? ddq_max[j] : tau_max[j];
        if (!isfinite(p_) || !isfinite(q_) || !isfinite(r_)) return TD_BAD_INPUT;
        arg[0] = &ds; arg[1] = &p_; arg[2] = &q_; arg[3] = &r_; arg[4] = &lo; arg[5] = &hi;
        opvc_topp_tridiag_rows(arg, res, iw, wk, 0);
        w->A[r0] = res_[0]; w->B[r0] = res_[1]; w->C[r0] = res_[2];
        w->A[r0 + 1] = res_[3]; w->B[r0 + 1] = res_[4]; w->C[r0 + 1] = res_[5];
        for (size_t q = r0; q < r0 + 2; ++q) {
          /* (a, b̄) coordinates: A x + B y = (B - A) Δs a + (A + B) b̄ */
          w->AaF[q] = (w->B[q] - w->A[q]) * ds; w->AbF[q] = w->A[q] + w->B[q];
          w->iBF[q] = w->B[q] != 0.0 ? 1.0 / w->B[q] : 0.0;
          w->iAaF[q] = w->AaF[q] != 0.0 ? 1.0 / w->AaF[q] : 0.0;
        }
      }
    }
  }
  /* every profile stays in the velocity box 0 <= b <= bmax: the rows that cannot be active in
   * it are left out of every pass but the braking profile's (on the cylinder 85 % of them) */
  const size_t o = (size_t)k * M;
  double alo, ahi;
  td_arange(w->AaF + o, w->AbF + o, w->C + o, w->iAaF + o, M, ds, 0.0, bmax[k], bmax[k + 1], &alo, &ahi);
  const double bh = 0.5 * (bmax[k] + bmax[k + 1]);
  int q = 0;
  for (int r = 0; r < M; ++r) {
    const size_t i = o + r, j = *pk + q; /* j <= i: compacted */
    if (td_inactive(w->AaF[i], w->AbF[i], w->C[i], alo, ahi, bh)) continue;
    w->As[j] = w->A[i]; w->Bs[j] = w->B[i]; w->Cs[j] = w->C[i]; w->rid[j] = r;
    w->Aa[j] = w->AaF[i]; w->Ab[j] = w->AbF[i]; w->iB[j] = w->iBF[i]; w->iAa[j] = w->iAaF[i];
    ++q;
  }
  w->mk[k] = (int)*pk;
  *pk += q;
  return 0;
}

static int td_limits_ok(int n, const double* hi, const double* lo) {
  for (int j = 0; j < n; ++j)
    if (!(hi[j] > lo[j]) || !isfinite(hi[j]) || !isfinite(lo[j])) return 0;
  return 1;
}

/* Grid and torque model: s (K+1) nodes, per interval midpoint (K x n, row-major) the torque
 * model τ = m a + c b̄ + g and the joint-acceleration model q̈ = dq a + ddq b̄, bmax (K+1) the
 * joint-velocity bound of b at the nodes, the limits (n each). Returns 0, or TD_BAD_INPUT. */
int opvc_topp_tridiag_set_grid(void* wv, const double* s, const double* m, const double* c, const double* g,
                    const double* dq, const double* ddq, const double* bmax, const double* tau_max,
                    const double* tau_min, const double* ddq_max, const double* ddq_min) {
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)wv;
  const int K = w->K;
  for (int k = 0; k <= K; ++k) {
    if (!isfinite(s[k]) || !isfinite(bmax[k]) || bmax[k] < 0) return TD_BAD_INPUT;
    if (k > 0 && !(s[k] > s[k - 1])) return TD_BAD_INPUT;
  }
  if (!td_limits_ok(w->n, tau_max, tau_min) || !td_limits_ok(w->n, ddq_max, ddq_min)) return TD_BAD_INPUT;
  w->have_grid = 0;
  memcpy(w->s, s, sizeof(double) * (size_t)(K + 1));
  memcpy(w->bmax, bmax, sizeof(double) * (size_t)(K + 1));
  for (int k = 0; k < K; ++k) w->ds[k] = s[k + 1] - s[k];
  size_t pk = 0; /* the kept rows so far (<= k*M: compacted in place) */
  for (int k = 0; k < K; ++k)
    if (td_interval(w, k, m, c, g, dq, ddq, tau_max, tau_min, ddq_max, ddq_min, &pk)) return TD_BAD_INPUT;
  w->mk[K] = (int)pk;
  w->have_grid = 1; /* the previous solution stays: a warm start blends it with an interior point */
  return 0;
}

/* Another torque model (m, c, g: K x n as in set_grid; only the intervals k >= i0 are read) and
 * torque limits on the intervals k >= i0, the grid, the acceleration rows and the intervals before
 * i0 as they are: for solves from i0 or later (a re-plan over the remaining path). Returns 0, or
 * TD_BAD_INPUT (then the grid must be set again). */
int opvc_topp_tridiag_set_model(void* wv, int i0, const double* m, const double* c, const double* g,
                     const double* tau_max, const double* tau_min) {
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)wv;
  const int K = w->K;
  if (!w->have_grid || i0 < 0 || i0 >= K) return TD_BAD_INPUT;
  if (!td_limits_ok(w->n, tau_max, tau_min)) return TD_BAD_INPUT;
  w->have_grid = 0;
  size_t pk = (size_t)w->mk[i0];
  for (int k = i0; k < K; ++k)
    if (td_interval(w, k, m, c, g, NULL, NULL, tau_max, tau_min, NULL, NULL, &pk)) return TD_BAD_INPUT;
  w->mk[K] = (int)pk;
  w->have_grid = 1;
  return 0;
}

/* ---- two-variable LP (Seidel's incremental algorithm, deterministic order) ---------------- */

static double td_tol(double a, double x, double b, double y, double c) {
  return 1e-12 * (fabs(a * x) + fabs(b * y) + fabs(c)) + 1e-14;
}

/* max cx x + cy y s.t. A[i] x + B[i] y <= C[i] (i < m), xl <= x <= xu, yl <= y <= yu.
 * 0 and the optimum in (xo, yo), or 1 if infeasible. */
static int td_lp2(int m, const double* A, const double* B, const double* C, double xl, double xu,
                  double yl, double yu, double cx, double cy, double* xo, double* yo) {
  if (xl > xu || yl > yu) return 1;
  double x = cx >= 0 ? xu : xl, y = cy >= 0 ? yu : yl;
  for (int i = 0; i < m; ++i) {
    double a = A[i], b = B[i], c = C[i];
    const double ex = a * x + b * y - c; /* the tolerance only for the rows that fail exactly */
    if (ex <= 0.0 || ex <= td_tol(a, x, b, y, c)) continue;
    /* the optimum of the first i+1 rows lies on row i's line */
    int byx = fabs(b) >= fabs(a); /* parameter t = x (y on the line), else t = y */
    if (fabs(a) + fabs(b) == 0.0) return 1; /* 0 <= c < 0 */
    double tl, tu, e0, f0;
    if (byx) { tl = xl; tu = xu; } else { tl = yl; tu = yu; }
    /* the other coordinate u = (c - p t)/q with p, q the row's (t, u) coefficients */
    double p = byx ? a : b, q = byx ? b : a;
    double ul = byx ? yl : xl, uu = byx ? yu : xu;
    /* u >= ul: (c - p t)/q >= ul ; u <= uu */
    for (int side = 0; side < 2; ++side) {
      /* constraint: sgn (c - p t)/q <= sgn bound, sgn = +1 upper, -1 lower */
      double sg = side ? -1.0 : 1.0, bound = side ? ul : uu;
      e0 = -sg * p / q; f0 = sg * bound - sg * c / q; /* e0 t <= f0 */
      if (e0 > 0) { double v = f0 / e0; if (v < tu) tu = v; }
      else if (e0 < 0) { double v = f0 / e0; if (v > tl) tl = v; }
      else if (f0 < -1e-14 * (fabs(bound) + fabs(c / q)) - 1e-14) return 1;
    }
    for (int j = 0; j < i; ++j) {
      double pj = byx ? A[j] : B[j], qj = byx ? B[j] : A[j];
      double e = pj - qj * p / q, f = C[j] - qj * c / q; /* e t <= f */
      double sc = 1e-12 * (fabs(C[j]) + fabs(qj * c / q)) + 1e-14;
      if (fabs(e) <= 1e-13 * (fabs(pj) + fabs(qj * p / q))) { /* parallel to row i */
        if (f < -sc) return 1;
        continue;
      }
      double v = f / e;
      if (e > 0) { if (v < tu) tu = v; }
      else if (v > tl) tl = v;
    }
    if (tl > tu) {
      double sc = 1e-12 * (fabs(tl) + fabs(tu)) + 1e-14;
      if (tl > tu + sc) return 1;
      tu = tl = 0.5 * (tl + tu);
    }
    double ct = byx ? (cx - cy * a / b) : (cy - cx * b / a);
    double t = ct >= 0 ? tu : tl;
    double u = (c - p * t) / q;
    if (byx) { x = t; y = u; } else { y = t; x = u; }
  }
  *xo = x; *yo = y;
  return 0;
}

/* y-range of interval k's rows at b_k = x (intersected with [yl, yu]); 0 if nonempty. */
static int td_yrange(const double* A, const double* B, const double* iB, const double* C, int m,
                     double x, double* yl, double* yu) {
  double lo = *yl, hi = *yu;
  for (int r = 0; r < m; ++r) {
    double rhs = C[r] - A[r] * x, b = B[r];
    if (b > 0) { double v = rhs * iB[r]; if (v < hi) hi = v; }
    else if (b < 0) { double v = rhs * iB[r]; if (v > lo) lo = v; }
    else if (rhs < -td_tol(A[r], x, 0, 0, C[r])) { *yl = lo; *yu = lo - 1.0; return 1; }
  }
  *yl = lo; *yu = hi;
  return !(lo <= hi + 1e-12 * (fabs(lo) + fabs(hi)) + 1e-14);
}

/* td_yrange at two points x1, x2 in one pass over the rows (the forward pass's two profiles). */
static void td_yrange2(const double* A, const double* B, const double* iB, const double* C, int m,
                       double x1, double x2, double* l1, double* u1, double* l2, double* u2) {
  double lo1 = *l1, hi1 = *u1, lo2 = *l2, hi2 = *u2;
  for (int r = 0; r < m; ++r) {
    const double b = B[r];
    if (b == 0.0) continue; /* a row on b_k alone: the sets already hold it */
    const double v1 = (C[r] - A[r] * x1) * iB[r], v2 = (C[r] - A[r] * x2) * iB[r];
    if (b > 0) { if (v1 < hi1) hi1 = v1; if (v2 < hi2) hi2 = v2; }
    else { if (v1 > lo1) lo1 = v1; if (v2 > lo2) lo2 = v2; }
  }
  *l1 = lo1; *u1 = hi1; *l2 = lo2; *u2 = hi2;
}

/* Backward pass: controllable sets C_k = [L_k, U_k] for k = K .. i0; returns the first (largest)
 * k whose set is empty, or -1. */
static int td_backward(opvc_topp_tridiag_ws* w, int i0) {
  const int K = w->K;
  w->L[K] = 0.0; w->U[K] = 0.0;
  for (int k = K - 1; k >= i0; --k) {
    const size_t o = (size_t)w->mk[k];
    const double *A = w->As + o, *B = w->Bs + o, *C = w->Cs + o;
    const int m = w->mk[k + 1] - w->mk[k];
    double xo, yo, cap = w->bmax[k];
    if (td_lp2(m, A, B, C, 0.0, cap, w->L[k + 1], w->U[k + 1], 1.0, 0.0, &xo, &yo)) return k;
    w->U[k] = xo;
    double yl = w->L[k + 1], yu = w->U[k + 1];
    if (!td_yrange(A, B, w->iB + o, C, m, 0.0, &yl, &yu)) w->L[k] = 0.0;
    else {
      if (td_lp2(m, A, B, C, 0.0, cap, w->L[k + 1], w->U[k + 1], -1.0, 0.0, &xo, &yo)) return k;
      w->L[k] = xo;
    }
  }
  return -1;
}

/* The maximum-braking profile from b_{i0} = b0: b_{k+1} the least value >= 0 the rows of interval
 * k allow at b_k; where no value meets every row (the state is beyond the limits), the least value
 * the lower-bounding rows allow, but not above b_k (no speeding up). */
static void td_brake(opvc_topp_tridiag_ws* w, int i0, double b0) {
  const int K = w->K, M = w->m;
  for (int k = 0; k < i0; ++k) w->b[k] = w->bprev[k];
  w->b[i0] = b0;
  for (int k = i0; k < K; ++k) {
    const double *A = w->A + (size_t)k * M, *B = w->B + (size_t)k * M, *C = w->C + (size_t)k * M;
    double lo = 0.0, hi = INFINITY, x = w->b[k];
    for (int r = 0; r < M; ++r) {
      if (B[r] < 0) { double v = (C[r] - A[r] * x) / B[r]; if (v > lo) lo = v; }
      else if (B[r] > 0) { double v = (C[r] - A[r] * x) / B[r]; if (v < hi) hi = v; }
    }
    w->b[k + 1] = (lo <= hi || lo <= x) ? lo : x;
  }
}

/* Stage term 2Δs/(√x + √y) and its derivatives in x, y from 1/(√x + √y), 1/√x, 1/√y (CasADi
 * opvc_topp_tridiag_stage: no division of its own). */
static void td_stage(double iS, double iu, double iv, double ds, double* out) {
  const casadi_real* arg[4] = {&iS, &iu, &iv, &ds};
  casadi_real* res[6] = {out, out + 1, out + 2, out + 3, out + 4, out + 5};
  casadi_real wk[8 + 1];
  casadi_int iw[0 + 1];
  opvc_topp_tridiag_stage(arg, res, iw, wk, 0);
}

/* One pass over the intervals: with upd, first the step of the last iteration (primal ap, dual
 * ad: b, slacks, duals; the bounds' slack steps are ±Δb); then 1/s of every active row and bound,
 * the objective gradient gr, the matrix H + Aᵀ D A, D = λ/s, factored as it is formed (LDLᵀ on
 * nodes i0+1 .. K-1: inverse pivots ldl_d, multipliers ldl_l; *bad = 0 if positive definite),
 * the predictor's forward sweep L y = -gr (into dx), *rsum = Σ |rd_k| b_k of the dual residual
 * rd = ∇f + Aᵀλ and *gap = Σ sλ; returns T. */
static double td_assemble(opvc_topp_tridiag_ws* w, int i0, int upd, double ap, double ad, double* gap,
                          double* rsum, int* bad) {
  const int K = w->K;
  const int* ro = w->ro;
  const double *Aw = w->Aw, *Bw = w->Bw, *dsa = w->dsa, *dla = w->dla, *ds = w->ds;
  const double *dlla = w->dlla, *dlua = w->dlua;
  double *b = w->b, *lam = w->lam, *sl = w->sl, *isl = w->isl, *dx = w->dx;
  double *lml = w->lml, *lmu = w->lmu, *sll = w->sll, *slu = w->slu;
  double *isll = w->isll, *islu = w->islu, *gr = w->gr, *ldd = w->ldl_d, *ldl = w->ldl_l;
  double T = 0.0, gp = 0.0, rs = 0.0, out[6];
  double sq0 = sqrt(b[i0]), isq0 = 1.0 / sq0;
  double grc = 0.0, rdc = 0.0, dgc = 0.0; /* node k's terms from interval k-1 */
  double dprev = 0.0, lprev = 0.0, yprev = 0.0;
  int fail = 0;
  for (int k = i0; k < K; ++k) {
    const int k1 = k + 1;
    if (upd && k1 < K) {
      const double d = ap * dx[k1];
      b[k1] += d; sll[k1] += d; slu[k1] -= d;
      lml[k1] += ad * dlla[k1]; lmu[k1] += ad * dlua[k1];
    }
    const double sq1 = sqrt(b[k1]), isq1 = 1.0 / sq1;
    td_stage(1.0 / (sq0 + sq1), isq0, isq1, ds[k], out);
    sq0 = sq1; isq0 = isq1;
    T += out[0];
    double g0 = 0.0, g1 = 0.0, h00 = 0.0, h01 = 0.0, h11 = 0.0;
    if (k > i0) { g0 = out[1]; h00 = out[3]; }
    if (k1 < K) { g1 = out[2]; h11 = out[5]; }
    if (k > i0 && k1 < K) h01 = out[4];
    const double grk = grc + g0;
    gr[k] = grk; grc = g1;
    for (int p = ro[k]; p < ro[k1]; ++p) {
      if (upd) { sl[p] += ap * dsa[p]; lam[p] += ad * dla[p]; }
      const double a = Aw[p], bb = Bw[p], l = lam[p];
      const double sr = sl[p], is = 1.0 / sr, d = l * is;
      isl[p] = is;
      gp += sr * l;
      g0 += a * l; g1 += bb * l;
      h00 += a * a * d; h01 += a * bb * d; h11 += bb * bb * d;
    }
    double rdk = rdc + g0, dgk = dgc + h00;
    rdc = g1; dgc = h11;
    if (k > i0) {
      const double ip = 1.0 / (sll[k] * slu[k]); /* both reciprocals from one division */
      const double il = slu[k] * ip, iu = sll[k] * ip;
      isll[k] = il; islu[k] = iu;
      gp += sll[k] * lml[k] + slu[k] * lmu[k];
      rdk += lmu[k] - lml[k];
      dgk += lml[k] * il + lmu[k] * iu;
      rs += fabs(rdk) * b[k];
      double dd = dgk - (k > i0 + 1 ? lprev * lprev * dprev : 0.0);
      /* cancellation when neighbouring rows are nearly active together: floor the pivot */
      if (!(dgk > 0.0) || !isfinite(dd)) fail = 1;
      if (dd < 1e-13 * dgk) dd = 1e-13 * dgk;
      const double id = 1.0 / dd;
      const double lk = k1 < K ? h01 * id : 0.0;
      ldd[k] = id; ldl[k] = lk;
      const double y = -grk - (k > i0 + 1 ? lprev * yprev : 0.0);
      dx[k] = y; yprev = y;
      dprev = dd; lprev = lk;
    }
  }
  gr[K] = grc;
  *gap = gp; *rsum = rs; *bad = fail;
  return T;
}

/* The backward sweep D Lᵀ x = y of the tridiagonal solve (y in dx, x over it). */
static void td_back(opvc_topp_tridiag_ws* w, int i0) {
  const int K = w->K;
  double* x = w->dx;
  const double *l = w->ldl_l, *id = w->ldl_d;
  x[i0] = 0.0; x[K] = 0.0;
  if (K - 1 <= i0) return;
  x[K - 1] *= id[K - 1];
  for (int k = K - 2; k > i0; --k) x[k] = x[k] * id[k] - l[k] * x[k + 1];
}

/* Predictor (affine) step: rhs = -∇f (the rows' λ terms cancel for the target t = 0; its forward
 * sweep done by td_assemble), Δx, Δs = -A Δx, Δλ = -λ - (λ/s) Δs (Δs Δλ only: dsa for the rows,
 * dsla/dsua for the bounds); the fraction to the boundary (*ap, *ad), the sums for μ_aff
 * (*s1 = Σ s Δλ, *s2 = Σ Δs λ, *s3 = Σ Δs Δλ; gap = Σ s λ) and, for the corrector's right-hand
 * side, c1 = Aᵀ(1/s) and c2 = Aᵀ(Δs Δλ / s) (bounds included). */
static void td_predict(opvc_topp_tridiag_ws* w, int i0, double gap, double* ap, double* ad, double* s1,
                       double* s2, double* s3) {
  const int K = w->K;
  const int* ro = w->ro;
  const double *Aw = w->Aw, *Bw = w->Bw, *lam = w->lam, *isl = w->isl;
  const double *lml = w->lml, *lmu = w->lmu, *isll = w->isll, *islu = w->islu;
  double *dsa = w->dsa, *dx = w->dx, *c1 = w->dll, *c2 = w->dlu;
  double *dsla = w->dsla, *dsua = w->dsua;
  td_back(w, i0);
  double amp = 0.0, amd = 0.0, a2 = 0.0, a3 = 0.0, cu = 0.0, cv = 0.0;
  for (int k = i0; k < K; ++k) {
    const double dx0 = dx[k], dx1 = dx[k + 1];
    double u0 = 0.0, u1 = 0.0, v0 = 0.0, v1 = 0.0;
    for (int p = ro[k]; p < ro[k + 1]; ++p) {
      const double A = Aw[p], B = Bw[p], is = isl[p], l = lam[p];
      const double dsv = -(A * dx0 + B * dx1);
      const double dlv = -l - l * is * dsv;
      const double pr = dsv * dlv;
      dsa[p] = pr; /* the corrector needs the product only */
      const double q = -dsv * is;
      if (q > amp) amp = q;
      if (-dlv > amd * l) amd = -dlv / l; /* λ > 0: divides only when the max grows */
      a2 += dsv * l; a3 += pr;
      const double e = pr * is;
      u0 += A * is; u1 += B * is; v0 += A * e; v1 += B * e;
    }
    u0 += cu; v0 += cv; cu = u1; cv = v1;
    if (k > i0) {
      const double dl = dx0, du = -dx0, il = isll[k], iu = islu[k], ll = lml[k], lu = lmu[k];
      const double vl = -ll - ll * il * dl;
      const double vu = -lu - lu * iu * du;
      const double pl = dl * vl, pu = du * vu;
      dsla[k] = pl; dsua[k] = pu;
      double q = -dl * il; if (q > amp) amp = q;
      q = -du * iu; if (q > amp) amp = q;
      if (-vl > amd * ll) amd = -vl / ll;
      if (-vu > amd * lu) amd = -vu / lu;
      a2 += dl * ll + du * lu; a3 += pl + pu;
      /* lower row -b <= 0 (coefficient -1), upper b <= up (+1) */
      u0 += -il + iu;
      v0 += -pl * il + pu * iu;
    }
    c1[k] = u0; c2[k] = v0;
  }
  c1[K] = cu; c2[K] = cv;
  *ap = amp > 1.0 ? 1.0 / amp : 1.0; /* the largest affine step */
  *ad = amd > 1.0 ? 1.0 / amd : 1.0;
  *s1 = -gap - a2; *s2 = a2; *s3 = a3; /* s Δλ + λ Δs = -s λ per row: Σ s Δλ = -gap - Σ Δs λ */
}

/* Corrector step for the target t = σμ - Δs_aff Δλ_aff per row: rhs = -∇f - σμ c1 + c2, Δx,
 * Δs = -A Δx, Δλ = t/s - λ - (λ/s) Δs (over the predictor's arrays, each slot read first; the
 * bounds' Δs = ±Δx not stored); the fraction to the boundary of the primal (*ap) and dual (*ad)
 * step. */
static void td_correct(opvc_topp_tridiag_ws* w, int i0, double smu, double tau, double* ap, double* ad) {
  const int K = w->K;
  const int* ro = w->ro;
  const double *Aw = w->Aw, *Bw = w->Bw, *lam = w->lam, *isl = w->isl;
  const double *lml = w->lml, *lmu = w->lmu, *isll = w->isll, *islu = w->islu;
  const double *c1 = w->dll, *c2 = w->dlu, *gr = w->gr, *l = w->ldl_l;
  const double *dsla = w->dsla, *dsua = w->dsua;
  double *dsa = w->dsa, *dla = w->dla, *dx = w->dx;
  double *dlla = w->dlla, *dlua = w->dlua;
  if (K - 1 > i0) { /* L y = rhs */
    dx[i0 + 1] = -gr[i0 + 1] - smu * c1[i0 + 1] + c2[i0 + 1];
    for (int k = i0 + 2; k < K; ++k) dx[k] = -gr[k] - smu * c1[k] + c2[k] - l[k - 1] * dx[k - 1];
  }
  td_back(w, i0);
  double amp = 0.0, amd = 0.0; /* max of -Δs/s, -Δλ/λ */
  for (int k = i0; k < K; ++k) {
    const double dx0 = dx[k], dx1 = dx[k + 1];
    for (int p = ro[k]; p < ro[k + 1]; ++p) {
      const double is = isl[p], lp = lam[p];
      const double t = smu - dsa[p]; /* the predictor's Δs Δλ */
      const double dsv = -(Aw[p] * dx0 + Bw[p] * dx1);
      const double dlv = t * is - lp - lp * is * dsv;
      dsa[p] = dsv; dla[p] = dlv;
      const double q = -dsv * is;
      if (q > amp) amp = q;
      if (-dlv > amd * lp) amd = -dlv / lp; /* λ > 0: divides only when the max grows */
    }
    if (k > i0) {
      const double il = isll[k], iu = islu[k], ll = lml[k], lu = lmu[k];
      const double tl = smu - dsla[k], tu = smu - dsua[k];
      const double dl = dx0, du = -dx0;
      const double vl = tl * il - ll - ll * il * dl;
      const double vu = tu * iu - lu - lu * iu * du;
      dlla[k] = vl; dlua[k] = vu;
      double q = -dl * il; if (q > amp) amp = q;
      q = -du * iu; if (q > amp) amp = q;
      if (-vl > amd * ll) amd = -vl / ll;
      if (-vu > amd * lu) amd = -vu / lu;
    }
  }
  *ap = amp > tau ? tau / amp : 1.0; /* fraction tau to the boundary */
  *ad = amd > tau ? tau / amd : 1.0;
}

/* Screening: a row of interval k that holds with margin on the whole box a ∈ [a_lo, a_hi],
 * b̄ ∈ [0, b̄_hi] (b̄_hi from the upper box) cannot be active: dropped. Every iterate stays in the
 * upper box, and a's bounds come from rows that are kept (the row defining a bound reaches its own
 * bound on the box). The kept rows go compacted into Aw, Bw, Cr with their ranges in ro. (Finer
 * boxes, slices of b̄, drop a sixth more rows on the cylinder and cost more than they save.) */
static void td_screen(opvc_topp_tridiag_ws* w, int i0) {
  const int K = w->K, M = w->m;
  int p = 0;
  for (int k = 0; k <= i0; ++k) w->ro[k] = 0;
  for (int k = i0; k < K; ++k) {
    const size_t o = (size_t)w->mk[k];
    const double *Aa = w->Aa + o, *Ab = w->Ab + o, *C = w->Cs + o;
    const int m = w->mk[k + 1] - w->mk[k];
    const double xl = (k == i0) ? w->up[i0] : 0.0, xu = w->up[k], yu = w->up[k + 1];
    const double bh = 0.5 * (xu + yu);
    double alo, ahi;
    td_arange(Aa, Ab, C, w->iAa + o, m, w->ds[k], xl, xu, yu, &alo, &ahi);
    w->ro[k] = p;
    for (int r = 0; r < m; ++r) {
      if (td_inactive(Aa[r], Ab[r], C[r], alo, ahi, bh)) continue;
      w->Aw[p] = w->As[o + r]; w->Bw[p] = w->Bs[o + r]; w->Cr[p] = C[r];
      w->ri[p] = k * M + w->rid[o + r];
      ++p;
    }
  }
  w->ro[K] = p;
}

/* Solve from node i0 (0 <= i0 < K) with b_{i0} = b0 (= ṡ0²). warm != 0 starts from the previous
 * solution (when there is one: its b, and its duals if it started at i0 or before); tau_max caps
 * the fraction to the boundary. b_out (K+1): the solution (nodes before i0: the previous solution,
 * or 0), or the maximum-braking profile when infeasible. info (8): T, iterations, U_{i0} (largest
 * feasible b0), L_{i0}, final gap, row count, first empty-set node (or -1), relaxation.
 * Returns TD_OPTIMAL, TD_INFEASIBLE_START (b0 outside [L_{i0}, U_{i0}]), TD_INFEASIBLE_PATH (no
 * feasible profile from any start: a set is empty), TD_MAX_ITER or TD_BAD_INPUT. */
static int td_solve(opvc_topp_tridiag_ws* w, int i0, double b0, int warm, double tau_max, double* b_out,
                    double* info) {
  const int K = w->K, M = w->m;
  for (int i = 0; i < 8; ++i) info[i] = 0.0;
  if (!w->have_grid || i0 < 0 || i0 >= K || !isfinite(b0) || b0 < 0) return TD_BAD_INPUT;
  if (!w->have_prev) for (int k = 0; k <= K; ++k) w->bprev[k] = 0.0;
  int empty = td_backward(w, i0);
  info[6] = empty;
  info[2] = empty >= 0 ? -1.0 : w->U[i0];
  info[3] = empty >= 0 ? -1.0 : w->L[i0];
  double tolb = 1e-9 * (w->U[i0] + 1e-9);
  if (empty >= 0 || b0 > w->U[i0] + tolb || b0 < w->L[i0] - tolb) {
    td_brake(w, i0, b0);
    double T = 0.0;
    for (int k = i0; k < K; ++k) {
      double sq = sqrt(w->b[k]) + sqrt(w->b[k + 1]);
      T += sq > 0 ? 2 * w->ds[k] / sq : INFINITY;
    }
    info[0] = T;
    memcpy(b_out, w->b, sizeof(double) * (size_t)(K + 1));
    return empty >= 0 ? TD_INFEASIBLE_PATH : TD_INFEASIBLE_START;
  }
  if (b0 > w->U[i0]) b0 = w->U[i0];
  if (b0 < w->L[i0]) b0 = w->L[i0];
  /* upper box: the sets' bound enlarged (never above the velocity bound) */
  for (int k = i0 + 1; k < K; ++k) {
    double u = w->U[k] * (1.0 + 1e-3) + 1e-9;
    w->up[k] = u < w->bmax[k] ? u : w->bmax[k];
  }
  w->up[i0] = b0; w->up[K] = 0.0;
  for (int k = 0; k < i0; ++k) w->b[k] = w->bprev[k];
  /* interior start: RHO of the greedy profile (TOPP-RA's: the top of the y-range inside the
   * sets, near-optimal but on the boundary) plus 1 - RHO of the profile midway in the y-range
   * (strictly interior); the blend is strictly interior and close to the optimum */
  w->b[i0] = b0;
  double xg = b0;
  for (int k = i0; k < K - 1; ++k) {
    const size_t o = (size_t)w->mk[k];
    double yl = w->L[k + 1], yu = w->U[k + 1], gl = yl, gu = yu;
    td_yrange2(w->As + o, w->Bs + o, w->iB + o, w->Cs + o, w->mk[k + 1] - w->mk[k], w->b[k], xg,
               &yl, &yu, &gl, &gu);
    if (yu < yl) yu = yl;
    double y = yl + 0.5 * (yu - yl);
    if (!(y > 0)) y = 1e-12 * (w->U[k + 1] + 1e-12);
    w->b[k + 1] = y;
    xg = gu >= gl ? gu : gl;
    w->dx[k + 1] = xg;
  }
  for (int k = i0 + 1; k < K; ++k) w->b[k] = TD_RHO * w->dx[k] + (1.0 - TD_RHO) * w->b[k];
  w->b[K] = 0.0;
  if (warm && w->have_prev) {
    /* blend towards the previous solution as far as the rows allow (θ of the interior start) */
    double th = TD_WARM_THETA;
    for (int k = i0; k < K; ++k) {
      const size_t o = (size_t)w->mk[k];
      double x1 = w->b[k], y1 = w->b[k + 1];
      double x0 = (k == i0) ? b0 : w->bprev[k], y0 = (k + 1 == K) ? 0.0 : w->bprev[k + 1];
      for (int r = 0; r < w->mk[k + 1] - w->mk[k]; ++r) {
        double si = w->Cs[o + r] - w->As[o + r] * x1 - w->Bs[o + r] * y1;
        double sp = w->Cs[o + r] - w->As[o + r] * x0 - w->Bs[o + r] * y0;
        if (sp < 0) { double t = -sp / (0.9 * si - sp); if (t > th) th = t; }
      }
      if (k > i0) {
        double sp = w->up[k] - x0, si = w->up[k] - x1;
        if (sp < 0) { double t = -sp / (0.9 * si - sp); if (t > th) th = t; }
        if (x0 < 0) { double t = -x0 / (0.9 * x1 - x0); if (t > th) th = t; }
      }
    }
    if (th < 1.0)
      for (int k = i0 + 1; k < K; ++k) w->b[k] = th * w->b[k] + (1 - th) * w->bprev[k];
  }
  td_screen(w, i0);
  /* fold the fixed nodes into the right-hand sides; relax rows the start touches */
  double relax = 0.0;
  for (int k = i0; k < K; ++k) {
    for (int q = w->ro[k]; q < w->ro[k + 1]; ++q) {
      double a = w->Aw[q], bb = w->Bw[q], c = w->Cr[q];
      if (k == i0) { c -= a * b0; a = 0.0; }
      if (k + 1 == K) bb = 0.0;
      double sr = c - a * w->b[k] - bb * w->b[k + 1];
      double smin = 1e-10 * (fabs(c) + fabs(a * w->b[k]) + fabs(bb * w->b[k + 1]) + 1e-6);
      if (sr < smin) { relax = fmax(relax, smin - sr); c += smin - sr; }
      w->Aw[q] = a; w->Bw[q] = bb; w->Cr[q] = c;
    }
  }
  info[7] = relax;
  /* initial duals: λ = μ0/s, plus (warm, from the same or a later start node) the previous
   * solution's duals of the same rows: near the new optimum's, which a small change of the model
   * moves little (the primal start alone leaves Aᵀλ far from -∇f) */
  const int wdual = warm && w->have_prev && i0 >= w->prev_i0;
  double T0 = 0.0;
  for (int k = i0; k < K; ++k) {
    double sq = sqrt(w->b[k]) + sqrt(w->b[k + 1]);
    T0 += 2 * w->ds[k] / sq;
  }
  const int nrows = w->ro[K] - w->ro[i0] + 2 * (K - 1 - i0);
  double mu0 = (warm && w->have_prev ? TD_WARM_MU0 : TD_MU0) * T0 / (nrows > 0 ? nrows : 1);
  for (int k = i0; k < K; ++k) {
    for (int q = w->ro[k]; q < w->ro[k + 1]; ++q) {
      double sr = w->Cr[q] - w->Aw[q] * w->b[k] - w->Bw[q] * w->b[k + 1];
      w->sl[q] = sr; /* slacks are iterated themselves (no cancellation in C - A b near 0) */
      w->lam[q] = mu0 / sr + (wdual ? w->lamp[w->ri[q]] : 0.0);
    }
  }
  for (int k = i0 + 1; k < K; ++k) {
    w->sll[k] = w->b[k]; w->slu[k] = w->up[k] - w->b[k];
    w->lml[k] = mu0 / w->sll[k] + (wdual ? w->lmlp[k] : 0.0);
    w->lmu[k] = mu0 / w->slu[k] + (wdual ? w->lmup[k] : 0.0);
  }
  int status = TD_MAX_ITER, it = 0;
  double T = T0, gap = 0.0, rsum_prev = INFINITY, ap = 0.0, ad = 0.0;
  const int max_iter = 200;
  for (it = 0; it <= max_iter; ++it) {
    const int nr = nrows;
    double rsum;
    int bad;
    T = td_assemble(w, i0, it > 0, ap, ad, &gap, &rsum, &bad);
#ifdef TD_DEBUG
    fprintf(stderr, "it %d T %.12g gap %.3e rsum %.3e\n", it, T, gap, rsum);
#endif
    /* T − T* <= gap + Σ |rd_k| b_k (convexity): both small against T */
    if (gap <= TD_GAP_TOL * T && rsum <= TD_RES_TOL * T) { status = TD_OPTIMAL; break; }
    /* near the optimum rounding in ∇f + Aᵀλ (large λ of degenerate active rows) can stall the
     * dual residual: accepted once it stops falling */
    const int near = gap <= 1e-9 * T && rsum <= 1e-7 * T;
    if (near && gap <= TD_GAP_TOL * T && rsum > 0.5 * rsum_prev) { status = TD_OPTIMAL; break; }
    rsum_prev = rsum;
    if (it == max_iter || bad) { if (near) status = TD_OPTIMAL; break; }
    double mu = gap / nr;
    double s1, s2, s3;
    td_predict(w, i0, gap, &ap, &ad, &s1, &s2, &s3);
    double mua = (gap + ad * s1 + ap * s2 + ap * ad * s3) / nr;
    double sig = mua / mu; sig = sig * sig * sig;
    if (sig > 1.0) sig = 1.0;
#ifdef TD_DEBUG
    fprintf(stderr, "   ap_aff %.3f ad_aff %.3f sig %.3e mu %.3e\n", ap, ad, sig, mu);
#endif
    /* fraction to the boundary -> 1 as the gap closes, once the affine step is nearly full
     * (superlinear steps near the optimum; earlier it can strand iterates on the boundary) */
    const double tau = (ap > 0.9 && ad > 0.9) ? fmin(tau_max, fmax(TD_TAU_MIN, 1.0 - gap / T))
                                              : TD_TAU_MIN;
    /* the centring target never below a tenth of the gap tolerance's: the slacks of active rows
     * need not (and in rounding must not) go to 0 faster than the residual does */
    const double smu = fmax(sig * mu, 0.1 * TD_GAP_TOL * T / nr);
    td_correct(w, i0, smu, tau, &ap, &ad); /* the step is taken by the next td_assemble */
  }
  w->b[i0] = b0; w->b[K] = 0.0;
  if (status != TD_OPTIMAL && warm && w->have_prev) {
    /* a warm start that did not converge: the cold start decides */
    int it_warm = it;
    status = td_solve(w, i0, b0, 0, tau_max, b_out, info);
    info[1] += it_warm;
    return status;
  }
  info[0] = T; info[1] = it; info[4] = gap; info[5] = nrows;
  memcpy(b_out, w->b, sizeof(double) * (size_t)(K + 1));
  if (status == TD_OPTIMAL) {
    memcpy(w->bprev, w->b, sizeof(double) * (size_t)(K + 1));
    memset(w->lamp + (size_t)i0 * M, 0, sizeof(double) * (size_t)(K - i0) * M);
    for (int q = w->ro[i0]; q < w->ro[K]; ++q) w->lamp[w->ri[q]] = w->lam[q];
    for (int k = i0 + 1; k < K; ++k) { w->lmlp[k] = w->lml[k]; w->lmup[k] = w->lmu[k]; }
    w->have_prev = 1; w->prev_i0 = i0;
  }
  return status;
}

/* The controllable sets [L_k, U_k] of b at the nodes from the last solve's start node on (its
 * backward pass; the start b0 is feasible iff L_{i0} <= b0 <= U_{i0} to 1e-9 relative). */
int opvc_topp_tridiag_sets(void* wv, double* L, double* U) {
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)wv;
  memcpy(L, w->L, sizeof(double) * (size_t)(w->K + 1));
  memcpy(U, w->U, sizeof(double) * (size_t)(w->K + 1));
  return 0;
}

int opvc_topp_tridiag_solve(void* wv, int i0, double b0, int warm, double* b_out, double* info) {
  opvc_topp_tridiag_ws* w = (opvc_topp_tridiag_ws*)wv;
  int status = td_solve(w, i0, b0, warm, TD_TAU_MAX, b_out, info);
  if (status == TD_MAX_ITER) {
    /* the long steps stranded an iterate (a pivot broke down): the fixed fraction decides */
    const double it = info[1];
    status = td_solve(w, i0, b0, 0, TD_TAU_MIN, b_out, info);
    info[1] += it;
  }
  return status;
}
