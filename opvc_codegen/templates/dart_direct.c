/* opvc_dart_direct: DART's skeleton stepped from C (runtime/dart_direct.py). */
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
