/* Adaptive Radau IIA (3 stages, order 5) for a compiled system, with sample instants.
 *
 * The engine's integrator: it integrates x' = f(t, x, u, p, d) from a system's compiled
 * `dynamics` function (CasADi's C calling convention) with Hairer & Wanner's RADAU5 method
 * (Solving ODEs II, IV.8): simplified Newton on the transformed collocation system (one real
 * and one complex LU), the embedded error estimate, the predictive (Gustafsson) step-size
 * controller and the collocation polynomial as dense output; the same algorithm and constants
 * as scipy's Radau, the engine's reference method, so both take nearly the same steps.
 *
 * The Jacobian df/dx is a forward difference of the compiled f (n_x extra evaluations), which
 * measured cheaper than a compiled exact one for the loops of this project.
 *
 * Sample instants k*T (sample_period_s > 0): steps end exactly on them; there the system's
 * compiled `update` maps (t, x, u, p, d) to the new discrete memory d (a held torque, a
 * controller's discrete state), f jumps, and the integration goes on with the step size, the
 * Jacobian and the Newton start it had: a restart costs one evaluation of `update` and one of f.
 *
 * All memory is owned by the solver (pm3_ivp_new / pm3_ivp_free); outputs go to caller arrays.
 */
#ifndef PM3_IVP_H
#define PM3_IVP_H

typedef long long int pm3_int;
typedef int (*pm3_casadi_fn)(const double **arg, double **res, pm3_int *iw, double *w, int mem);
typedef int (*pm3_casadi_work)(pm3_int *sz_arg, pm3_int *sz_res, pm3_int *sz_iw, pm3_int *sz_w);

typedef struct {
    int n_x, n_u, n_p, n_d;
    pm3_casadi_fn dynamics;           /* (t, x, u, p, d) -> (xdot, ...): only xdot is read */
    pm3_casadi_work dynamics_work;
    pm3_casadi_fn update;             /* (t, x, u, p, d) -> d_next; NULL when n_d == 0 */
    pm3_casadi_work update_work;
    const double *u;                  /* n_u, held constant */
    const double *p;                  /* n_p */
    const double *x0;                 /* n_x */
    const double *d0;                 /* n_d, the memory before the first sample instant */
    double t_stop_s;
    double sample_period_s;           /* > 0: update d at k*T, k = 0, 1, ... (k*T <= t_stop); 0: never */
    double rtol;
    const double *atol;               /* n_x */
    const double *nominal;            /* n_x, typical sizes: the finite-difference increments */
    double max_step_s;                /* <= 0: unbounded */
    long long max_steps;              /* <= 0: unbounded */
    double max_wall_time_s;           /* <= 0: unbounded */
    int n_out;
    const double *t_out;              /* n_out increasing output times in [0, t_stop] */
    double *x_out;                    /* n_out * n_x, row-major */
    double *d_out;                    /* n_out * n_d, row-major: memory after any update at t_out */
} pm3_problem;

typedef struct {
    long long steps, rejected, nfev, njev, nlu, updates;
    double t_s;                       /* time reached */
} pm3_stats;

enum {
    PM3_RUNNING = 0,                  /* reached t_until < t_stop */
    PM3_DONE = 1,                     /* reached t_stop */
    PM3_STEP_TOO_SMALL = -1,
    PM3_MAX_STEPS = -2,
    PM3_MAX_WALL_TIME = -3,
    PM3_EVAL_FAILED = -4,             /* f or update not finite at an accepted point */
    PM3_SINGULAR = -5,
    PM3_BAD_PROBLEM = -6,
};

typedef struct pm3_ivp pm3_ivp;

/* A solver for the problem (which must outlive it), or NULL when memory is short. */
pm3_ivp *pm3_ivp_new(const pm3_problem *problem);
/* Integrate on to t_until (clipped to t_stop), writing every output time reached; a status above. */
int pm3_ivp_advance(pm3_ivp *ivp, double t_until);
/* Statistics so far; the state at the time reached (n_x) and the memory (n_d). */
void pm3_ivp_stats(const pm3_ivp *ivp, pm3_stats *stats);
const double *pm3_ivp_state(const pm3_ivp *ivp);
const double *pm3_ivp_memory(const pm3_ivp *ivp);
void pm3_ivp_free(pm3_ivp *ivp);

#endif
