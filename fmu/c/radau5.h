/* Fixed-step 3-stage Radau IIA (order 5, L-stable, stiffly accurate) with simplified Newton.
 *
 * Part of the pm3rrr FMU runtime: the Co-Simulation doStep integrates the model's continuous
 * states with it, using the model's exact (generated) Jacobian.  The code is generic in the state
 * dimension; the caller owns all memory (see radau_work_size).
 */
#ifndef PM3_RADAU5_H
#define PM3_RADAU5_H

#include <stddef.h>

/* x' = f(t, x): return 0 on success, nonzero when f could not be evaluated or is not finite. */
typedef int (*radau_rhs)(void *ctx, double t, const double *x, double *xdot);
/* J = df/dx at (t, x), dense column-major n x n: return 0 on success. */
typedef int (*radau_jac)(void *ctx, double t, const double *x, double *jac);

typedef struct {
    int n;
    double *jac;   /* n*n     */
    double *mat;   /* (3n)^2  iteration matrix, LU in place */
    double *z;     /* 3n      stage increments */
    double *dz;    /* 3n      Newton update */
    double *f;     /* 3n      stage derivatives */
    double *xs;    /* n       stage state */
    int *piv;      /* 3n      pivots */
    double eta;    /* theta/(1-theta) of the last converged Newton iteration (Hairer's stopping rule) */
} RadauWork;

enum { RADAU_OK = 0, RADAU_NEWTON_FAILED = 1, RADAU_EVAL_FAILED = 2 };

/* Number of doubles and ints a RadauWork of dimension n needs. */
size_t radau_doubles(int n);
size_t radau_ints(int n);
/* Point the work arrays into caller-owned blocks of radau_doubles(n) doubles and radau_ints(n) ints. */
void radau_bind(RadauWork *w, int n, double *doubles, int *ints);
/* Keep the factored iteration matrix ((3n)^2 doubles) and its pivots (3n ints) elsewhere: in
 * memory the caller saves with its state, so a restored state reuses exactly the same matrix. */
void radau_bind_matrix(RadauWork *w, double *mat, int *piv);

/* One step of size h from (t, x); on RADAU_OK, x holds x(t + h).  nominal[i] > 0 is the typical size
 * of state i.  With the scaled increment norm |dz| = max_i |dz_i| / (nominal_i + |x_i|) and the
 * contraction rate theta = |dz_k| / |dz_k-1|, Newton stops when theta/(1-theta) |dz_k| < tol (the
 * estimated remaining error; the first iteration uses the rate of the previous step, so a linear
 * problem costs one iteration) and fails when it stops contracting.  Newton starts from z_start
 * (3n stage increments, see radau_extrapolate) or, if it is NULL, from zero.  *iterations receives
 * the number of Newton iterations. */
int radau_step(RadauWork *w, radau_rhs f, radau_jac jac, void *ctx, double t, double h, double *x,
               const double *nominal, double tol, int max_iterations, const double *z_start, int flags,
               int *iterations);

/* flags of radau_step.  RADAU_AFFINE: f is affine in x with a Jacobian that does not change over
 * the step (it depends on no time, state or input), so the stage equations are linear and the
 * first simplified-Newton iteration, with the exact matrix, solves them: it is the only one.
 * RADAU_REUSE_MATRIX: w->mat already holds the factored iteration matrix for this h; jac is not
 * called.  Exact for RADAU_AFFINE; otherwise a simplified Newton iteration with an older Jacobian,
 * which converges more slowly, or fails, and the caller then retries with a fresh one. */
enum { RADAU_AFFINE = 1, RADAU_REUSE_MATRIX = 2 };

/* The Newton start of the next step: the last step's collocation polynomial (through 0 and its
 * stage increments z_last, step h_last) extrapolated to the stages of a step h that starts where
 * the last one ended (Hairer & Wanner, Solving ODEs II, IV.8), as increments from its start.  On
 * RADAU_OK, w->z holds the step's own stage increments for the next call. */
void radau_extrapolate(int n, const double *z_last, double h_last, double h, double *z_start);

#endif
