/* opvc_dart_direct: DART's skeleton stepped from C (runtime/dart_direct.py). */
#include <math.h>
typedef void (*opvc_fv)(void *);
typedef void (*opvc_fvd)(void *, double);
typedef double (*opvc_gd)(const void *);
typedef void *(*opvc_getdof)(void *, unsigned long);
typedef unsigned long (*opvc_ndofs)(const void *);
typedef int (*opvc_row)(void *, long long);
#define OPVC_DART_MAXDOF 64

typedef struct {
    void *skel;
    void *dof[OPVC_DART_MAXDOF];
    long long n;
    double h;
    opvc_fv fwd;
    opvc_fvd int_v, int_q, set_force;
    opvc_gd get_q, get_dq;
} opvc_dart;

long long opvc_dart_size(void) { return (long long)sizeof(opvc_dart); }

/* fns: computeForwardDynamics, integrateVelocities, integratePositions, DegreeOfFreedom::setForce,
   ::getPosition, ::getVelocity, Skeleton::getDof(size_t), Skeleton::getNumDofs. 0 or < 0. */
int opvc_dart_bind(opvc_dart *d, void *skel, void *const *fns, long long n, double h) {
    long long k;
    if (n < 1 || n > OPVC_DART_MAXDOF) return -1;
    if ((long long)((opvc_ndofs)fns[7])(skel) != n) return -2;
    d->skel = skel;
    d->n = n;
    d->h = h;
    d->fwd = (opvc_fv)fns[0];
    d->int_v = (opvc_fvd)fns[1];
    d->int_q = (opvc_fvd)fns[2];
    d->set_force = (opvc_fvd)fns[3];
    d->get_q = (opvc_gd)fns[4];
    d->get_dq = (opvc_gd)fns[5];
    for (k = 0; k < n; ++k) {
        d->dof[k] = ((opvc_getdof)fns[6])(skel, (unsigned long)k);
        if (!d->dof[k]) return -3;
    }
    return 0;
}

void opvc_dart_get(const opvc_dart *d, double *q, double *dq) {
    long long k;
    for (k = 0; k < d->n; ++k) {
        q[k] = d->get_q(d->dof[k]);
        dq[k] = d->get_dq(d->dof[k]);
    }
}

/* one step of length h under the joint forces tau, then the new state into q, dq */
void opvc_dart_step(const opvc_dart *d, const double *tau, double *q, double *dq) {
    long long k;
    for (k = 0; k < d->n; ++k) d->set_force(d->dof[k], tau[k]);
    d->fwd(d->skel);
    d->int_v(d->skel, d->h);
    d->int_q(d->skel, d->h);
    opvc_dart_get(d, q, dq);
}

/* The closed loop of step_engine.run's direct path: for i < n_max, ev = kernel(loop, i); stop
   before the plant on stop1/stop2; the plant steps under cmd and writes q, dq (the kernel's
   measurement block); stop after it on any other nonzero event. out = [steps, i, ev]. */
void opvc_dart_run(const opvc_dart *d, opvc_row kernel, void *loop, long long n_max, const double *cmd,
                   double *q, double *dq, int stop1, int stop2, long long *out) {
    long long i, n = 0;
    int ev = 0;
    for (i = 0; i < n_max; ++i) {
        ev = kernel(loop, i);
        if (ev && (ev == stop1 || ev == stop2)) break;
        opvc_dart_step(d, cmd, q, dq);
        n = i + 1;
        if (ev) break;
    }
    if (i == n_max) i = n_max - 1; /* Python's for-loop index after a full loop (-1 if none) */
    out[0] = n;
    out[1] = i;
    out[2] = ev;
}

/* ---- the realistic plant (RobotPlant.step in C): delay FIFO, clipping, friction, armature ---- */
typedef struct { double *data; long long rows, cols; } opvc_eigen_mat; /* Eigen::MatrixXd */
typedef struct { double *data; long long rows; } opvc_eigen_vec;       /* Eigen::VectorXd */
typedef const void *(*opvc_getref)(const void *);
typedef void (*opvc_uloop)(char **, const long long *, const long long *, void *);
typedef void (*opvc_gesv)(const long long *, const long long *, double *, const long long *,
                          long long *, double *, const long long *, long long *);

typedef struct {
    long long n, delay, friction, tanh_on, armature;
    const double *tau_max, *inv_tau_max, *fv, *fc, *vs_div, *vs_pos, *arm;
    double *fifo;         /* delay x n ring buffer */
    long long *fstate;    /* [position, primed, tau_hold given] */
    const double *tau_hold;
    double *tau, *tau_f;  /* the applied (clipped) torque and the friction torque of the last step */
    double *due, *force, *B, *x, *th;
    long long *ipiv;
    long long *count;     /* [steps, saturated_steps] */
    opvc_getref mass, cg;
    opvc_gesv gesv;
    opvc_uloop tanh_loop;
    void *tanh_data;
} opvc_plant;

long long opvc_plant_size(void) { return (long long)sizeof(opvc_plant); }

/* B (n x n, column-major) and C + G (n) of DART at the skeleton's state; -1 on a shape mismatch */
int opvc_plant_dyn(const opvc_dart *d, const opvc_plant *p, double *B, double *cg) {
    const opvc_eigen_mat *M = (const opvc_eigen_mat *)p->mass(d->skel);
    const opvc_eigen_vec *c = (const opvc_eigen_vec *)p->cg(d->skel);
    long long k, n = d->n;
    if (M->rows != n || M->cols != n || c->rows != n) return -1;
    for (k = 0; k < n * n; ++k) B[k] = M->data[k];
    for (k = 0; k < n; ++k) cg[k] = c->data[k];
    return 0;
}

/* numpy's tanh ufunc loop over n contiguous doubles (the same routine np.tanh runs) */
void opvc_plant_tanh(const opvc_plant *p, const double *x, double *y, long long n) {
    char *args[2];
    long long steps[2] = {(long long)sizeof(double), (long long)sizeof(double)};
    args[0] = (char *)x;
    args[1] = (char *)y;
    p->tanh_loop(args, &n, steps, p->tanh_data);
}

static int opvc_finite(double v) { return v - v == 0.0; }

static double opvc_sign(double v) { return v > 0.0 ? 1.0 : (v < 0.0 ? -1.0 : (v == 0.0 ? 0.0 : v)); }

/* RobotPlant.step from the command cmd and the state's velocity dq0 (friction at q̇_k): the new
   state into q, dq. 1 saturated, 0 not; -1 non-finite command (delay: before the FIFO), -2
   non-finite torque due, -3 non-finite state after the step, -4 singular B + J, -5 DART's B or
   C + G not of size n. The same operations in the same order as the Python code. */
int opvc_plant_step(const opvc_dart *d, opvc_plant *p, const double *cmd, const double *dq0,
                    double *q, double *dq) {
    long long k, r, n = p->n;
    const double *tau = cmd, *force;
    int bad = 0, over = 0;
    if (p->delay) {
        double *slot;
        for (k = 0; k < n; ++k)
            if (!opvc_finite(cmd[k])) return -1;
        if (!p->fstate[1]) {
            const double *src = p->fstate[2] ? p->tau_hold : cmd;
            for (r = 0; r < p->delay; ++r)
                for (k = 0; k < n; ++k) p->fifo[r * n + k] = src[k];
            p->fstate[1] = 1;
        }
        slot = p->fifo + p->fstate[0] * n;
        for (k = 0; k < n; ++k) {
            p->due[k] = slot[k];
            slot[k] = cmd[k];
        }
        p->fstate[0] = (p->fstate[0] + 1) % p->delay;
        tau = p->due;
    }
    for (k = 0; k < n; ++k) {
        double v = fabs(tau[k]) * p->inv_tau_max[k];
        if (!opvc_finite(v)) bad = 1;
        else if (v > 1.0) over = 1;
    }
    if (bad) {
        if (tau != p->due)
            for (k = 0; k < n; ++k) p->due[k] = tau[k]; /* for the message */
        return -2;
    }
    if (over) {
        p->count[1] += 1;
        for (k = 0; k < n; ++k) {
            double t = tau[k] < p->tau_max[k] ? tau[k] : p->tau_max[k];
            p->tau[k] = t > -p->tau_max[k] ? t : -p->tau_max[k];
        }
    } else {
        for (k = 0; k < n; ++k) p->tau[k] = tau[k];
    }
    force = p->tau;
    if (p->friction) {
        if (p->tanh_on) {
            for (k = 0; k < n; ++k) p->x[k] = dq0[k] / p->vs_div[k];
            opvc_plant_tanh(p, p->x, p->th, n);
        }
        for (k = 0; k < n; ++k) {
            double sigma = (p->tanh_on && p->vs_pos[k] != 0.0) ? p->th[k] : opvc_sign(dq0[k]);
            p->tau_f[k] = -(p->fv[k] * dq0[k] + p->fc[k] * sigma);
            p->force[k] = p->tau[k] + p->tau_f[k];
        }
        force = p->force;
    }
    if (p->armature) {
        /* (B + J) q̈ = τ − C − G by LAPACK dgesv (numpy.linalg.solve's routine), DART gets τ − J q̈ */
        long long one = 1, info = 0;
        if (opvc_plant_dyn(d, p, p->B, p->x) != 0) return -5; /* B into B, C + G into x */
        for (k = 0; k < n; ++k) {
            p->B[k * n + k] += p->arm[k];
            p->x[k] = force[k] - p->x[k];
        }
        p->gesv(&n, &one, p->B, &n, p->ipiv, p->x, &n, &info);
        if (info != 0) return -4;
        for (k = 0; k < n; ++k) p->force[k] = force[k] - p->arm[k] * p->x[k];
        force = p->force;
    }
    opvc_dart_step(d, force, q, dq);
    p->count[0] += 1;
    for (k = 0; k < n; ++k)
        if (!opvc_finite(q[k]) || !opvc_finite(dq[k])) return -3;
    return over;
}

/* The measurement of sensors.SensorModel for block row j: q + σ_q n_q, q̇ + σ_q̇ n_q̇ (the noise
   drawn ahead by the caller, same streams), all NaN when the dropout draw u < p. */
typedef struct {
    long long active;
    double sq, sdq, drop;
    const double *zq, *zdq, *u;  /* (rows, n), (rows, n), (rows,) */
    long long dropped;
} opvc_sensor;

long long opvc_sensor_size(void) { return (long long)sizeof(opvc_sensor); }

/* The general closed loop of step_engine.run over steps i0 <= i < i1 (sensor block row i - i0):
   measure, ev = kernel(loop, i), stop before the plant on stop1/stop2, the plant step
   (opvc_plant_step) under the command in the trace row (column o_tau), its applied torque and
   saturation into the row, stop on any other nonzero event or plant error.
   out = [steps taken (i + 1 of the last plant step, 0 if none), last i, ev, plant error]. */
void opvc_plant_run(const opvc_dart *d, opvc_plant *p, opvc_row kernel, void *loop, long long i0,
                    long long i1, double *trace, long long nout, long long o_tau, long long o_app,
                    long long o_sat, double *q, double *dq, double *qm, double *dqm, double *qn,
                    double *dqn, opvc_sensor *s, int stop1, int stop2, long long *out) {
    long long i, k, n = p->n, taken = 0;
    int ev = 0, err = 0;
    for (i = i0; i < i1; ++i) {
        double *row = trace + i * nout;
        int rc;
        if (s->active) {
            long long j = i - i0;
            for (k = 0; k < n; ++k) {
                qm[k] = s->sq != 0.0 ? q[k] + s->sq * s->zq[j * n + k] : q[k];
                dqm[k] = s->sdq != 0.0 ? dq[k] + s->sdq * s->zdq[j * n + k] : dq[k];
            }
            if (s->drop != 0.0 && s->u[j] < s->drop) {
                s->dropped += 1;
                for (k = 0; k < n; ++k) qm[k] = dqm[k] = NAN;
            }
        }
        ev = kernel(loop, i);
        if (ev && (ev == stop1 || ev == stop2)) break;
        taken = i + 1;
        for (k = 0; k < n; ++k) row[o_app + k] = 0.0;
        rc = opvc_plant_step(d, p, row + o_tau, dq, qn, dqn);
        if (rc < 0) {
            err = rc;
            break;
        }
        row[o_sat] = (double)rc;
        for (k = 0; k < n; ++k) {
            row[o_app + k] = p->tau[k];
            q[k] = qn[k];
            dq[k] = dqn[k];
        }
        if (ev) break;
    }
    out[0] = taken;
    out[1] = i;
    out[2] = ev;
    out[3] = err;
}
