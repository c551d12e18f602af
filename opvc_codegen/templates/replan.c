
/* ---- opvc_replan's re-plan (template opvc_codegen/templates/replan.c) -----------------------------
 * The loop of opvc_runtime.control.replan.OPVCReplan.plan in C, around three CasADi functions:
 * @JOINT@ (θ, the shrunk limits of one joint), @MODEL@ (the corrected torque model of one interval
 * and joint) and @CELL@ (one horizon cell's A0, A1, A2 of (34) on the new profile). The TOPP is
 * the generated tridiagonal solver, called through the pointers of the spec. All memory is made by
 * @NAME@_create: a step allocates nothing.
 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L /* pthread under -std=c99 */
#endif
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include "@NAME@.h"

const char* @NAME@_formulation_hash(void) { return "@HASH@"; }

typedef int (*rp_row_fn)(const void*, long long);
typedef int (*rp_set_model_fn)(void*, int, const double*, const double*, const double*,
                               const double*, const double*);
typedef int (*rp_solve_fn)(void*, int, double, int, double*, double*);
typedef int (*rp_sets_fn)(void*, double*, double*);

/* the leading members of opvc_step_loop (the generated step headers) */
typedef struct { const void* d; double* state; const double* meas; double* trace; double* cmd; } rp_loop;

typedef struct {
  @NAME@_spec sp;
  @NAME@_info info;
  double *m, *c, *g;          /* K x nj the corrected model of the plan */
  double *sig, *half, *mid;   /* nj the noise σ̂, the half range and middle of the limits */
  double *g1, *rh;            /* nj 1 + θ and r̂ of the plan */
  double *b_sol, *b_new, *a_new; /* K+1 the solver's output, K+1 / K the plan */
  double *L, *U;              /* K+1 the controllable sets of the last backward pass */
  double *q, *v, *a, *meas;   /* the observer: q̂, v̂, q̈_cmd (nj), the measurement block the kernel reads (4 nj) */
  double sol[8];
  long long pending_at;       /* the row index at which the plan in flight takes effect (-1: none) */
  long long pending_k0;       /* its first changed interval */
  int warm;
  int inflight, ready;        /* a plan requested and not yet switched to; it gave a profile */
  int on_nominal, pending_nominal; /* the profile in force is the nominal one; the pending one is */
  /* the request: the step's (s, ṡ, s̈, row) and its estimator state S_dτ, S_ττ, σ̂², r̂ (4 nj) */
  double js, jsd, jsdd, *snap;
  long long ji;
  /* the planning thread (spec.threaded): the step waits for it only at the switch */
  pthread_t th;
  pthread_mutex_t mu;
  pthread_cond_t go, fin;
  int job, done, quit, has_thread;
} rp_ws;

static double* rp_alloc(size_t n, int* ok) {
  double* p = (double*)calloc(n ? n : 1, sizeof(double));
  if (!p) *ok = 0;
  return p;
}

void @NAME@_free(void* wv) {
  rp_ws* w = (rp_ws*)wv;
  if (!w) return;
  if (w->has_thread) {
    pthread_mutex_lock(&w->mu);
    w->quit = 1;
    pthread_cond_signal(&w->go);
    pthread_mutex_unlock(&w->mu);
    pthread_join(w->th, NULL);
    pthread_mutex_destroy(&w->mu);
    pthread_cond_destroy(&w->go);
    pthread_cond_destroy(&w->fin);
  }
  free(w->snap);
  free(w->m); free(w->c); free(w->g); free(w->sig); free(w->half); free(w->mid); free(w->g1); free(w->rh);
  free(w->b_sol); free(w->b_new); free(w->a_new); free(w->L); free(w->U);
  free(w->q); free(w->v); free(w->a); free(w->meas);
  free(w);
}

static void rp_wait(rp_ws* w, int consume);
static void* rp_worker(void* arg);

void @NAME@_reset(void* wv, const double* q0, const double* dq0) {
  rp_ws* w = (rp_ws*)wv;
  if (w->inflight) rp_wait(w, 1);
  w->inflight = w->ready = 0;
  w->on_nominal = 1;
  w->pending_nominal = 0;
  for (long long j = 0; j < w->sp.nj; ++j) { w->q[j] = q0[j]; w->v[j] = dq0[j]; w->a[j] = 0.0; }
  memset(&w->info, 0, sizeof(w->info));
  w->info.last_planned = -1;
  w->info.fallback_to = -1.0;
  w->pending_at = -1;
  w->pending_k0 = 0;
  w->warm = 0;
}

void* @NAME@_create(const @NAME@_spec* spec) {
  if (!spec || spec->K < 3 || spec->nj < 1 || !spec->row || !spec->topp || !spec->set_model || !spec->sets ||
      !spec->solve || spec->period < 1 || spec->latency < 0)
    return NULL;
  rp_ws* w = (rp_ws*)calloc(1, sizeof(rp_ws));
  if (!w) return NULL;
  w->sp = *spec;
  int ok = 1;
  size_t K = (size_t)spec->K, n = (size_t)spec->nj;
  w->m = rp_alloc(K * n, &ok); w->c = rp_alloc(K * n, &ok); w->g = rp_alloc(K * n, &ok);
  w->sig = rp_alloc(n, &ok); w->half = rp_alloc(n, &ok); w->mid = rp_alloc(n, &ok);
  w->g1 = rp_alloc(n, &ok); w->rh = rp_alloc(n, &ok);
  w->b_sol = rp_alloc(K + 1, &ok); w->b_new = rp_alloc(K + 1, &ok); w->a_new = rp_alloc(K, &ok);
  w->L = rp_alloc(K + 1, &ok); w->U = rp_alloc(K + 1, &ok);
  w->q = rp_alloc(n, &ok); w->v = rp_alloc(n, &ok); w->a = rp_alloc(n, &ok); w->meas = rp_alloc(4 * n, &ok);
  w->snap = rp_alloc(4 * n, &ok);
  if (!ok) { @NAME@_free(w); return NULL; }
  if (spec->threaded) {
    if (pthread_mutex_init(&w->mu, NULL) || pthread_cond_init(&w->go, NULL) || pthread_cond_init(&w->fin, NULL) ||
        pthread_create(&w->th, NULL, rp_worker, w)) {
      @NAME@_free(w);
      return NULL;
    }
    w->has_thread = 1;
  }
  @NAME@_reset(w, w->q, w->v); /* zeros until the run's reset */
  return w;
}

void @NAME@_get_info(void* wv, @NAME@_info* info) {
  rp_ws* w = (rp_ws*)wv;
  if (w->inflight) rp_wait(w, 0); /* the plan in flight has written its counts */
  *info = w->info;
}

/* one solve from node i0 at b0 = ṡ²: warm once the run has an optimal solve, cold if that fails
 * (not an infeasible start: the start test does not depend on the warm start) */
static int rp_solve(rp_ws* w, int i0, double b0) {
  rp_solve_fn solve = (rp_solve_fn)w->sp.solve;
  int st = solve(w->sp.topp, i0, b0, w->warm, w->b_sol, w->sol);
  w->info.solve_iterations += w->sol[1];
  if (st != 0 && st != 1 && w->warm) {
    st = solve(w->sp.topp, i0, b0, 0, w->b_sol, w->sol);
    w->info.solve_iterations += w->sol[1];
  }
  if (st == 0) w->warm = 1;
  return st;
}

/* the first node j in (i0, K-2) where the braking profile b_new is inside the controllable sets
 * of the last backward pass (the solver's start test), -1 if none before it reaches 0 */
static int rp_first_replannable(rp_ws* w, int i0) {
  const int K = (int)w->sp.K;
  ((rp_sets_fn)w->sp.sets)(w->sp.topp, w->L, w->U);
  for (int j = i0 + 1; j < K - 2; ++j) {
    const double tol = @SET_TOL@ * (w->U[j] + 1e-9), b = w->b_new[j];
    if (b >= w->L[j] - tol && b <= w->U[j] + tol) return j;
    if (b <= 0.0) return -1;
  }
  return -1;
}

static void rp_kept(rp_ws* w, long long i, double s, long long code) {
  if (w->info.kept++ == 0) {
    w->info.kept_t = (double)i * w->sp.dt; w->info.kept_s = s; w->info.kept_code = code;
  }
}

/* the plan's model from i0 on (OPVCReplan.plan_model; ``factor`` in the critical regions) into
 * the TOPP's torque rows (the grid and the acceleration rows were set once); 0, or the
 * set_model error */
static int rp_model(rp_ws* w, int i0, double factor) {
  const @NAME@_spec* p = &w->sp;
  const int K = (int)p->K, n = (int)p->nj;
  const double* arg[11];
  double* res[3];
  const double zero = 0.0;
  casadi_real wm[@MODEL_SZW@ + 1];
  casadi_int iwm[@MODEL_SZIW@ + 1];
  const double kap_out = p->margin_sigma, kap_in = p->margin_sigma * factor;
  for (int k = i0; k < K; ++k) {
    const int crit = p->critical[k] != 0.0;
    const double* kap = crit ? &kap_in : &kap_out;
    for (int j = 0; j < n; ++j) {
      const size_t q = (size_t)k * n + j;
      arg[0] = w->g1 + j; arg[1] = w->rh + j; arg[2] = p->Gamma1 + q; arg[3] = p->Gamma2 + q; arg[4] = p->G + q;
      arg[5] = w->sig + j; arg[6] = w->half + j; arg[7] = w->mid + j; arg[8] = kap; arg[9] = &p->margin_headroom;
      arg[10] = crit ? &p->plan_margin_floor : &zero;
      res[0] = w->m + q; res[1] = w->c + q; res[2] = w->g + q;
      @MODEL@(arg, res, iwm, wm, 0);
    }
  }
  return ((rp_set_model_fn)p->set_model)(p->topp, i0, w->m, w->c, w->g, p->tau_max, p->tau_min);
}

/* the plan from (s, ṡ, s̈) at row i (OPVCReplan.plan, steps 1-4): pending, or kept, or none near the end */
static int rp_plan(rp_ws* w, const double* snap, double s, double sd, double sdd, long long i) {
  const @NAME@_spec* p = &w->sp;
  const int K = (int)p->K, n = (int)p->nj;
  /* 1. the start node (replan.start_node): the path state L later, s̈ held, is in node i0's
   * interval; the plan passes through it */
  const double lat = (double)p->latency * p->dt;
  const double s_L = (sdd < 0.0 && sd + sdd * lat < 0.0) ? s + sd * sd / (-2.0 * sdd)
                                                         : s + sd * lat + 0.5 * sdd * lat * lat;
  int lo = 0, hi = K + 1; /* first node with s_k > s_L, in [lo, hi) */
  while (lo < hi) { int mid = (lo + hi) / 2; if (p->s[mid] > s_L) hi = mid; else lo = mid + 1; }
  int i0 = lo - 1;
  if (i0 < 0) i0 = 0;
  if (i0 >= K - 2) return 0;
  double b0 = sd * sd + 2.0 * sdd * (p->s[i0] - s);
  if (!(b0 > 0.0)) b0 = 0.0;
  /* 2. the corrected model on the limits shrunk by the noise margin (OPVCReplan.plan_model) */
  {
    const double* arg[10];
    double r_[5];
    double* res[5] = {r_, r_ + 1, r_ + 2, r_ + 3, r_ + 4};  /* the estimator state → the model's inputs */
    casadi_real wk[@JOINT_SZW@ + 1];
    casadi_int iw[@JOINT_SZIW@ + 1];
    double g1[64], rh[64];
    double pr[4] = {p->lam, p->reg2, p->theta_min, p->theta_max};
    if (n > 64) { rp_kept(w, i, s, 4); return 0; }
    for (int j = 0; j < n; ++j) {
      arg[0] = snap + j; arg[1] = snap + n + j; arg[2] = snap + 2 * n + j;
      arg[3] = snap + 3 * n + j; arg[4] = p->tau_max + j; arg[5] = p->tau_min + j;
      for (int k = 0; k < 4; ++k) arg[6 + k] = pr + k;
      @JOINT@(arg, res, iw, wk, 0);
      g1[j] = p->plan_learned ? r_[0] : 1.0; rh[j] = p->plan_learned ? r_[1] : 0.0; w->sig[j] = r_[2]; w->half[j] = r_[3]; w->mid[j] = r_[4];
    }
    for (int j = 0; j < n; ++j) { w->g1[j] = g1[j]; w->rh[j] = rh[j]; }
  }
  /* 3. the fast TOPP from node i0 at ṡ; if the larger critical margin leaves a critical region
   * unholdable (a set empty), the plain margin there */
  int status = -1;
  for (int pass = 0; pass < 2 && (pass == 0 || (status == 2 && p->plan_margin_critical != 1.0)); ++pass) {
    if (rp_model(w, i0, pass == 0 ? p->plan_margin_critical : 1.0)) { rp_kept(w, i, s, 4); return 0; }
    status = rp_solve(w, i0, b0);
  }
  if (status == 2) {
    /* the learned model cannot hold the rest of the path: back to the nominal profile, which
     * the QP scales as opvc_robust's (a stale plan could brake to rest on the way) */
    if (w->info.reverts++ == 0) { w->info.revert_t = (double)i * p->dt; w->info.revert_s = s; }
    if (w->on_nominal) return 0;
    memcpy(w->b_new, p->nominal_b, sizeof(double) * (size_t)(K + 1));
    memcpy(w->a_new, p->nominal_a, sizeof(double) * (size_t)K);
    w->pending_k0 = 0;
    w->pending_nominal = 1;
    return 1;
  }
  if (status != 0 && status != 1) { rp_kept(w, i, s, status); return 0; }
  memcpy(w->b_new, p->prof_b, sizeof(double) * (size_t)(K + 1));
  for (int k = i0; k <= K; ++k) w->b_new[k] = w->b_sol[k] > 0.0 ? w->b_sol[k] : 0.0;
  if (status == 1) {
    /* 4. too fast to brake in time: the maximum-braking profile up to the first node from which
     * the speed can be re-planned, the re-plan from there (to rest if none can) */
    double to = -1.0;
    const int j = rp_first_replannable(w, i0);
    if (j >= 0 && rp_solve(w, j, w->b_new[j]) == 0) {
      for (int k = j; k <= K; ++k) w->b_new[k] = w->b_sol[k] > 0.0 ? w->b_sol[k] : 0.0;
      to = p->s[j];
    }
    if (w->info.fallbacks++ == 0) {
      w->info.fallback_t = (double)i * p->dt; w->info.fallback_s = s; w->info.fallback_to = to;
      w->info.fallback_code = status;
    }
  }
  for (int k = 0; k <= K; ++k)
    if (!isfinite(w->b_new[k])) { rp_kept(w, i, s, 5); return 0; }
  for (int k = 0; k < K; ++k) w->a_new[k] = (w->b_new[k + 1] - w->b_new[k]) / (2.0 * (p->s[k + 1] - p->s[k]));
  w->info.replans++;
  w->pending_k0 = i0 > 0 ? i0 - 1 : 0; /* a_{i0-1} changes with b_{i0} */
  w->pending_nominal = 0;
  return 1;
}

static void* rp_worker(void* arg) {
  rp_ws* w = (rp_ws*)arg;
  pthread_mutex_lock(&w->mu);
  for (;;) {
    while (!w->job && !w->quit) pthread_cond_wait(&w->go, &w->mu);
    if (w->quit) break;
    w->job = 0;
    pthread_mutex_unlock(&w->mu);
    const int ready = rp_plan(w, w->snap, w->js, w->jsd, w->jsdd, w->ji);
    pthread_mutex_lock(&w->mu);
    w->ready = ready;
    w->done = 1;
    pthread_cond_signal(&w->fin);
  }
  pthread_mutex_unlock(&w->mu);
  return NULL;
}

/* wait for the plan in flight (threaded); ``consume``: it is switched to (or dropped) now */
static void rp_wait(rp_ws* w, int consume) {
  if (w->has_thread) {
    pthread_mutex_lock(&w->mu);
    while (!w->done) pthread_cond_wait(&w->fin, &w->mu);
    if (consume) w->done = 0;
    pthread_mutex_unlock(&w->mu);
  }
  if (consume) w->inflight = 0;
}

/* the request at row i: the snapshot, then the plan (on the thread, or here) */
static void rp_request(rp_ws* w, const double* st, double s, double sd, double sdd, long long i) {
  const @NAME@_spec* p = &w->sp;
  const int n = (int)p->nj;
  for (int j = 0; j < n; ++j) {
    w->snap[j] = st[p->o_S_dt + j]; w->snap[n + j] = st[p->o_S_tt + j];
    w->snap[2 * n + j] = st[p->o_var_r + j]; w->snap[3 * n + j] = st[p->o_r_hat + j];
  }
  w->inflight = 1;
  w->info.last_planned = i;
  w->pending_at = i + p->latency;
  if (!w->has_thread) { w->ready = rp_plan(w, w->snap, s, sd, sdd, i); return; }
  pthread_mutex_lock(&w->mu);
  w->js = s; w->jsd = sd; w->jsdd = sdd; w->ji = i;
  w->job = 1;
  pthread_cond_signal(&w->go);
  pthread_mutex_unlock(&w->mu);
}

/* 5. the switch: the plan becomes the step's profile (b, a and the horizon cells from k0 on) */
static void rp_switch(rp_ws* w, double* st) {
  const @NAME@_spec* p = &w->sp;
  const int K = (int)p->K, n = (int)p->nj, k0 = (int)w->pending_k0;
  memcpy(p->prof_b + k0, w->b_new + k0, sizeof(double) * (size_t)(K + 1 - k0));
  memcpy(p->prof_a + k0, w->a_new + k0, sizeof(double) * (size_t)(K - k0));
  const double* arg[7];
  double* res[3];
  casadi_real wk[@CELL_SZW@ + 1];
  casadi_int iw[@CELL_SZIW@ + 1];
  for (int c = 2 * k0; c < 2 * K; ++c) {
    const int k = c / 2;
    const double h = p->cell_s[c + 1] - p->cell_s[c];
    const double a = p->prof_a[k];
    const double b0 = p->prof_b[k] + 2.0 * a * (p->cell_s[c] - p->s[k]), b1 = 2.0 * a * h;
    const double* L = p->cell_L + (size_t)c * 4 * n;
    double* P = p->cell_P + (size_t)c * 5 * n;
    for (int j = 0; j < n; ++j) {
      arg[0] = &a; arg[1] = &b0; arg[2] = &b1;
      arg[3] = L + j; arg[4] = L + n + j; arg[5] = L + 2 * n + j; arg[6] = L + 3 * n + j;
      res[0] = P + j; res[1] = P + n + j; res[2] = P + 2 * n + j;
      @CELL@(arg, res, iw, wk, 0);
    }
  }
  st[p->o_gamma] = 1.0; /* the plan starts at the measured speed */
  st[p->o_x_prev] = 1.0;
  w->info.switches++;
  w->on_nominal = w->pending_nominal;
}

int @NAME@_row(void* wv, const void* loop, long long i) {
  rp_ws* w = (rp_ws*)wv;
  const @NAME@_spec* p = &w->sp;
  const rp_loop* Lp = (const rp_loop*)loop;
  double* st = Lp->state;
  const int settle = p->par[p->o_settle] != 0.0;
  if (!settle && w->inflight && i >= w->pending_at) {
    rp_wait(w, 1);
    if (w->ready) rp_switch(w, st);
  }
  const double s = st[p->o_s], sd = st[p->o_sd];
  int ev;
  const int n = (int)p->nj;
  if (p->obs_gain > 0.0 && p->par[p->o_meas_is_true] == 0.0) {
    /* the joint-state observer on the measured block (the kernel reads q_m, q̇_m) */
    rp_loop obs = *Lp;
    memcpy(w->meas, Lp->meas, sizeof(double) * 4 * (size_t)n);
    double *q_m = w->meas + 2 * n, *dq_m = w->meas + 3 * n;
    const double dt = p->dt, ell = p->obs_gain;
    for (int j = 0; j < n; ++j) {
      double q = w->q[j] + dt * w->v[j] + (0.5 * dt * dt) * w->a[j];
      double v = w->v[j] + dt * w->a[j];
      if (!p->obs_fb) q = q_m[j]; /* law (37): q as measured (module docstring of observer.py) */
      else if (isfinite(q_m[j])) q = q + ell * (q_m[j] - q);
      if (isfinite(dq_m[j])) v = v + ell * (dq_m[j] - v);
      w->q[j] = q;
      w->v[j] = v;
      q_m[j] = q;
      dq_m[j] = v;
    }
    obs.meas = w->meas;
    ev = ((rp_row_fn)p->row)(&obs, i);
    const double* row = Lp->trace + i * p->nout;
    for (int j = 0; j < n; ++j)
      w->a[j] = row[p->o_out_ddq_r + j] + (p->obs_fb ? row[p->o_out_fb + j] : 0.0);
  } else {
    ev = ((rp_row_fn)p->row)(loop, i);
  }
  const long long done = i + 1; /* steps run, this one included */
  if (!settle && !w->inflight && done >= p->start && (done - p->start) % p->period == 0 &&
      isfinite(sd) && isfinite(s)) {
    const double sdd = Lp->trace[i * p->nout + p->o_out_sdd];
    if (isfinite(sdd)) rp_request(w, st, s, sd, sdd, i);
  }
  return ev;
}
