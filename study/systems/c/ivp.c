/* Adaptive Radau IIA with sample instants (see ivp.h). */
#include "ivp.h"

#include <complex.h>
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define S6 2.449489742783178098197284074705891391965947480656670128432692567
#define NEWTON_MAXITER 6
#define MIN_FACTOR 0.2
#define MAX_FACTOR 10.0

/* Nodes, error weights, the eigen-decomposition of A^-1 (T, TI, its eigenvalues MU) and the
 * dense-output coefficients P of the 3-stage Radau IIA method (Hairer & Wanner, IV.8). */
static const double C[3] = {(4.0 - S6) / 10.0, (4.0 + S6) / 10.0, 1.0};
static const double E[3] = {(-13.0 - 7.0 * S6) / 3.0, (-13.0 + 7.0 * S6) / 3.0, -1.0 / 3.0};
static const double T[3][3] = {
    {0.09443876248897524, -0.14125529502095421, 0.03002919410514742},
    {0.25021312296533332, 0.20412935229379994, -0.38294211275726192},
    {1.0, 1.0, 0.0},
};
static const double TI[3][3] = {
    {4.17871859155190428, 0.32768282076106237, 0.52337644549944951},
    {-4.17871859155190428, -0.32768282076106237, 0.47662355450055044},
    {0.50287263494578682, -2.57192694985560522, 0.59603920482822492},
};
static const double P[3][3] = {
    {13.0 / 3.0 + 7.0 * S6 / 3.0, -23.0 / 3.0 - 22.0 * S6 / 3.0, 10.0 / 3.0 + 5.0 * S6},
    {13.0 / 3.0 - 7.0 * S6 / 3.0, -23.0 / 3.0 + 22.0 * S6 / 3.0, 10.0 / 3.0 - 5.0 * S6},
    {1.0 / 3.0, -8.0 / 3.0, 10.0 / 3.0},
};

struct pm3_ivp {
    const pm3_problem *pb;
    int n;
    double t, h_abs, h_abs_old, error_norm_old, newton_tol, t_old, h_last, next_sample;
    long long k_sample;
    int have_old, have_sol, current_jac, lu_valid, out_next;
    double *x, *f, *d, *J, *lu_real, *Z, *Zsol, *W, *dW, *F, *xs, *fs, *scale, *err, *ze, *xold, *cand;
    double lu_h; /* the step size the LU factors were made for */
    double mu_real;                /* the real eigenvalue of A^-1 and */
    double complex mu_complex;     /* its complex pair (one of them) */
    double complex *lu_complex, *rhs_c;
    int *piv_real, *piv_complex;
    /* CasADi work */
    const double **arg;
    double **res;
    pm3_int *iw;
    double *w, *yout;
    pm3_stats st;
    struct timespec start;
};

static double wall_since(const struct timespec *s) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)(now.tv_sec - s->tv_sec) + 1e-9 * (double)(now.tv_nsec - s->tv_nsec);
}

/* f(t, x) with the current memory into out; 0 on success (finite). */
static int rhs(pm3_ivp *s, double t, const double *x, double *out) {
    const pm3_problem *pb = s->pb;
    s->arg[0] = &t;
    s->arg[1] = x;
    s->arg[2] = pb->u;
    s->arg[3] = pb->p;
    s->arg[4] = s->d;
    memset(out, 0, sizeof(double) * s->n);
    s->res[0] = out;
    s->res[1] = NULL;
    s->st.nfev++;
    if (pb->dynamics(s->arg, s->res, s->iw, s->w, 0)) return 1;
    for (int i = 0; i < s->n; ++i)
        if (!isfinite(out[i])) return 1;
    return 0;
}

static int apply_update(pm3_ivp *s) {
    const pm3_problem *pb = s->pb;
    if (pb->n_d == 0 || !pb->update) return 0;
    double t = s->t;
    s->arg[0] = &t;
    s->arg[1] = s->x;
    s->arg[2] = pb->u;
    s->arg[3] = pb->p;
    s->arg[4] = s->d;
    s->res[0] = s->yout; /* a scratch of n_d: d must not change while update reads it */
    s->st.updates++;
    if (pb->update(s->arg, s->res, s->iw, s->w, 0)) return 1;
    for (int i = 0; i < pb->n_d; ++i) {
        if (!isfinite(s->yout[i])) return 1;
        s->d[i] = s->yout[i];
    }
    return 0;
}

static double rms(const double *v, const double *scale, int n, int m) {
    /* sqrt(mean((v / scale)^2)) over m blocks of n */
    double sum = 0.0;
    for (int k = 0; k < m; ++k)
        for (int i = 0; i < n; ++i) {
            double r = v[k * n + i] / scale[i];
            sum += r * r;
        }
    return sqrt(sum / (double)(n * m));
}

/* LU with partial pivoting of a column-major n x n matrix (real and complex). */
#define LU_FACTOR(NAME, TYPE, ABS)                                                   \
    static int NAME(TYPE *a, int n, int *piv) {                                      \
        for (int k = 0; k < n; ++k) {                                                \
            int p = k;                                                               \
            double best = ABS(a[k * n + k]);                                         \
            for (int i = k + 1; i < n; ++i)                                          \
                if (ABS(a[k * n + i]) > best) { best = ABS(a[k * n + i]); p = i; }   \
            if (!(best > 0.0) || !isfinite(best)) return 1;                          \
            piv[k] = p;                                                              \
            if (p != k)                                                              \
                for (int j = 0; j < n; ++j) {                                        \
                    TYPE tmp = a[j * n + k]; a[j * n + k] = a[j * n + p]; a[j * n + p] = tmp; \
                }                                                                    \
            TYPE inv = 1.0 / a[k * n + k];                                           \
            for (int i = k + 1; i < n; ++i) a[k * n + i] *= inv;                     \
            for (int j = k + 1; j < n; ++j) {                                        \
                TYPE ajk = a[j * n + k];                                             \
                if (ajk != 0.0)                                                      \
                    for (int i = k + 1; i < n; ++i) a[j * n + i] -= a[k * n + i] * ajk; \
            }                                                                        \
        }                                                                            \
        return 0;                                                                    \
    }
#define LU_SOLVE(NAME, TYPE)                                                         \
    static void NAME(const TYPE *a, int n, const int *piv, TYPE *b) {                \
        for (int k = 0; k < n; ++k)                                                  \
            if (piv[k] != k) { TYPE t = b[k]; b[k] = b[piv[k]]; b[piv[k]] = t; }     \
        for (int j = 0; j < n; ++j)                                                  \
            for (int i = j + 1; i < n; ++i) b[i] -= a[j * n + i] * b[j];             \
        for (int j = n - 1; j >= 0; --j) {                                           \
            b[j] /= a[j * n + j];                                                    \
            for (int i = 0; i < j; ++i) b[i] -= a[j * n + i] * b[j];                 \
        }                                                                            \
    }
LU_FACTOR(lu_real, double, fabs)
LU_FACTOR(lu_complex, double complex, cabs)
LU_SOLVE(solve_real, double)
LU_SOLVE(solve_complex, double complex)

/* Forward-difference Jacobian at (t, x), f = f(t, x): column-major into s->J. */
static int jacobian(pm3_ivp *s, double t, const double *x, const double *f) {
    const int n = s->n;
    const double *nominal = s->pb->nominal;
    memcpy(s->xs, x, sizeof(double) * n);
    s->st.njev++;
    for (int j = 0; j < n; ++j) {
        double delta = sqrt(DBL_EPSILON) * fmax(fabs(x[j]), nominal[j]);
        if (x[j] < 0) delta = -delta;
        double xj = x[j];
        s->xs[j] = xj + delta;
        delta = s->xs[j] - xj; /* the increment actually represented */
        if (rhs(s, t, s->xs, s->fs)) return 1;
        for (int i = 0; i < n; ++i) s->J[j * n + i] = (s->fs[i] - f[i]) / delta;
        s->xs[j] = xj;
    }
    s->current_jac = 1;
    return 0;
}

static int factor(pm3_ivp *s, double h) {
    const int n = s->n;
    const double mu_real = s->mu_real;
    const double complex mu_complex = s->mu_complex;
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) {
            double jij = s->J[j * n + i];
            s->lu_real[j * n + i] = (i == j ? mu_real / h : 0.0) - jij;
            s->lu_complex[j * n + i] = (i == j ? mu_complex / h : 0.0) - jij;
        }
    s->st.nlu += 2;
    if (lu_real(s->lu_real, n, s->piv_real) || lu_complex(s->lu_complex, n, s->piv_complex)) return 1;
    s->lu_valid = 1;
    s->lu_h = h;
    return 0;
}

/* Newton on the collocation system from Z (3n, the start; the solution on success). */
static int newton(pm3_ivp *s, double h, int *n_iter, double *rate_out) {
    const int n = s->n;
    const double m_real = s->mu_real / h;
    const double complex m_complex = s->mu_complex / h;
    for (int i = 0; i < 3; ++i) /* W = TI Z */
        for (int a = 0; a < n; ++a)
            s->W[i * n + a] = TI[i][0] * s->Z[a] + TI[i][1] * s->Z[n + a] + TI[i][2] * s->Z[2 * n + a];
    double dw_norm_old = -1.0, rate = -1.0;
    int converged = 0, k;
    for (k = 0; k < NEWTON_MAXITER; ++k) {
        int bad = 0;
        for (int i = 0; i < 3 && !bad; ++i) {
            for (int a = 0; a < n; ++a) s->xs[a] = s->x[a] + s->Z[i * n + a];
            bad = rhs(s, s->t + C[i] * h, s->xs, s->F + i * n);
        }
        if (bad) break;
        for (int a = 0; a < n; ++a) {
            double f0 = s->F[a], f1 = s->F[n + a], f2 = s->F[2 * n + a];
            s->dW[a] = TI[0][0] * f0 + TI[0][1] * f1 + TI[0][2] * f2 - m_real * s->W[a];
            double complex fc = (TI[1][0] + I * TI[2][0]) * f0 + (TI[1][1] + I * TI[2][1]) * f1 +
                                (TI[1][2] + I * TI[2][2]) * f2;
            s->rhs_c[a] = fc - m_complex * (s->W[n + a] + I * s->W[2 * n + a]);
        }
        solve_real(s->lu_real, n, s->piv_real, s->dW);
        solve_complex(s->lu_complex, n, s->piv_complex, s->rhs_c);
        for (int a = 0; a < n; ++a) {
            s->dW[n + a] = creal(s->rhs_c[a]);
            s->dW[2 * n + a] = cimag(s->rhs_c[a]);
        }
        double dw_norm = rms(s->dW, s->scale, n, 3);
        if (dw_norm_old >= 0.0) rate = dw_norm / dw_norm_old;
        if (rate >= 0.0 && (rate >= 1.0 || pow(rate, NEWTON_MAXITER - k) / (1.0 - rate) * dw_norm > s->newton_tol))
            break;
        for (int i = 0; i < 3 * n; ++i) s->W[i] += s->dW[i];
        for (int i = 0; i < 3; ++i) /* Z = T W */
            for (int a = 0; a < n; ++a)
                s->Z[i * n + a] = T[i][0] * s->W[a] + T[i][1] * s->W[n + a] + T[i][2] * s->W[2 * n + a];
        if (dw_norm == 0.0 || (rate >= 0.0 && rate / (1.0 - rate) * dw_norm < s->newton_tol)) {
            converged = 1;
            break;
        }
        dw_norm_old = dw_norm;
    }
    *n_iter = k + 1 > NEWTON_MAXITER ? NEWTON_MAXITER : k + 1;
    *rate_out = rate;
    return converged;
}

static double predict_factor(double h_abs, double h_abs_old, int have_old, double error_norm,
                             double error_norm_old) {
    double multiplier = 1.0;
    if (have_old && error_norm != 0.0) multiplier = h_abs / h_abs_old * pow(error_norm_old / error_norm, 0.25);
    if (error_norm == 0.0) return INFINITY;
    return fmin(1.0, multiplier) * pow(error_norm, -0.25);
}

static double initial_step(pm3_ivp *s) {
    const pm3_problem *pb = s->pb;
    const int n = s->n;
    for (int i = 0; i < n; ++i) s->scale[i] = pb->atol[i] + fabs(s->x[i]) * pb->rtol;
    double d0 = rms(s->x, s->scale, n, 1), d1 = rms(s->f, s->scale, n, 1);
    double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    double interval = s->next_sample - s->t;
    if (h0 > interval) h0 = interval;
    for (int i = 0; i < n; ++i) s->xs[i] = s->x[i] + h0 * s->f[i];
    if (rhs(s, s->t + h0, s->xs, s->fs)) return h0 * 1e-3;
    for (int i = 0; i < n; ++i) s->err[i] = s->fs[i] - s->f[i];
    double d2 = rms(s->err, s->scale, n, 1) / h0;
    double h1 = (d1 <= 1e-15 && d2 <= 1e-15) ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / fmax(d1, d2), 0.25);
    double h = fmin(100.0 * h0, h1);
    return h > interval ? interval : h;
}

/* The next sample instant after s->k_sample, or t_stop. */
static double next_breakpoint(const pm3_ivp *s) {
    const pm3_problem *pb = s->pb;
    if (pb->sample_period_s > 0.0) {
        double tk = (double)(s->k_sample + 1) * pb->sample_period_s;
        if (tk < pb->t_stop_s * (1.0 - 1e-13)) return tk;
    }
    return pb->t_stop_s;
}

pm3_ivp *pm3_ivp_new(const pm3_problem *pb) {
    if (pb->n_x <= 0 || pb->n_d < 0 || !pb->dynamics || !pb->dynamics_work || (pb->n_d > 0 && !pb->update)) return NULL;
    pm3_ivp *s = calloc(1, sizeof(pm3_ivp));
    if (!s) return NULL;
    const int n = pb->n_x;
    s->pb = pb;
    s->n = n;
    pm3_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0, a = 0, r = 0, iw = 0, w = 0;
    pb->dynamics_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    if (pb->update_work) {
        pb->update_work(&a, &r, &iw, &w);
        if (a > sz_arg) sz_arg = a;
        if (r > sz_res) sz_res = r;
        if (iw > sz_iw) sz_iw = iw;
        if (w > sz_w) sz_w = w;
    }
    if (sz_arg < 5) sz_arg = 5;
    if (sz_res < 2) sz_res = 2;
    size_t doubles = (size_t)n * 3 + (size_t)pb->n_d + (size_t)n * n * 2 + (size_t)n * 3 * 6 + (size_t)n * 6 +
                     (size_t)sz_w + (size_t)pb->n_d + 1;
    double *block = calloc(doubles, sizeof(double));
    s->lu_complex = calloc((size_t)n * n + (size_t)n, sizeof(double complex));
    s->piv_real = calloc((size_t)n * 2, sizeof(int));
    s->arg = calloc((size_t)sz_arg, sizeof(double *));
    s->res = calloc((size_t)sz_res, sizeof(double *));
    s->iw = calloc((size_t)sz_iw + 1, sizeof(pm3_int));
    if (!block || !s->lu_complex || !s->piv_real || !s->arg || !s->res || !s->iw) {
        free(block);
        s->x = NULL;
        pm3_ivp_free(s);
        return NULL;
    }
    double *b = block;
    s->x = b; b += n;
    s->f = b; b += n;
    s->xold = b; b += n;
    s->cand = b; b += n;
    s->d = b; b += pb->n_d;
    s->J = b; b += (size_t)n * n;
    s->lu_real = b; b += (size_t)n * n;
    s->Z = b; b += 3 * n;
    s->Zsol = b; b += 3 * n;
    s->W = b; b += 3 * n;
    s->dW = b; b += 3 * n;
    s->F = b; b += 3 * n;
    s->ze = b; b += 3 * n;
    s->xs = b; b += n;
    s->fs = b; b += n;
    s->scale = b; b += n;
    s->err = b; b += n;
    b += n; /* spare */
    s->w = b; b += sz_w;
    s->yout = b;
    s->rhs_c = s->lu_complex + (size_t)n * n;
    s->piv_complex = s->piv_real + n;
    memcpy(s->x, pb->x0, sizeof(double) * n);
    if (pb->n_d) memcpy(s->d, pb->d0, sizeof(double) * pb->n_d);
    s->t = 0.0;
    s->k_sample = 0;
    s->newton_tol = fmax(10.0 * DBL_EPSILON / pb->rtol, fmin(0.03, sqrt(pb->rtol)));
    s->mu_real = 3.0 + cbrt(9.0) - cbrt(3.0);
    s->mu_complex = (3.0 + 0.5 * (cbrt(3.0) - cbrt(9.0))) - 0.5 * I * (pow(3.0, 5.0 / 6.0) + pow(3.0, 7.0 / 6.0));
    clock_gettime(CLOCK_MONOTONIC, &s->start);
    s->st.t_s = 0.0;
    s->h_abs = -1.0; /* chosen at the first advance */
    return s;
}

void pm3_ivp_free(pm3_ivp *s) {
    if (!s) return;
    free(s->x);
    free(s->lu_complex);
    free(s->piv_real);
    free(s->arg);
    free(s->res);
    free(s->iw);
    free(s);
}

void pm3_ivp_stats(const pm3_ivp *s, pm3_stats *out) {
    *out = s->st;
    out->t_s = s->t;
}
const double *pm3_ivp_state(const pm3_ivp *s) { return s->x; }
const double *pm3_ivp_memory(const pm3_ivp *s) { return s->d; }

/* The last accepted step's collocation polynomial at u = (t - t_old) / h_last (0: the step's start,
 * 1: its end), minus shift (n values) when shift is not NULL, into out (n values). */
static void dense_point(const pm3_ivp *s, double u, const double *shift, double *out) {
    const int n = s->n;
    double u2 = u * u, u3 = u2 * u;
    for (int a = 0; a < n; ++a) {
        double q0 = 0, q1 = 0, q2 = 0;
        for (int i = 0; i < 3; ++i) {
            double z = s->Zsol[i * n + a];
            q0 += z * P[i][0];
            q1 += z * P[i][1];
            q2 += z * P[i][2];
        }
        double v = s->xold[a] + q0 * u + q1 * u2 + q2 * u3;
        out[a] = shift ? v - shift[a] : v;
    }
}

/* Write the output rows with t_out in (t_old, t_new) (or up to and including t_new when `closed`) from
 * the dense output of the last step; rows at exactly t_new take the current state and memory. */
static void write_outputs(pm3_ivp *s, double t_old, double h, int closed) {
    const pm3_problem *pb = s->pb;
    const int n = s->n;
    double t_new = t_old + h;
    while (s->out_next < pb->n_out) {
        double to = pb->t_out[s->out_next];
        if (to > t_new || (to == t_new && !closed)) break;
        double *row = pb->x_out + (size_t)s->out_next * n;
        if (to >= t_new || h <= 0.0)
            memcpy(row, s->x, sizeof(double) * n);
        else
            dense_point(s, (to - t_old) / h, NULL, row);
        if (pb->n_d) memcpy(pb->d_out + (size_t)s->out_next * pb->n_d, s->d, sizeof(double) * pb->n_d);
        s->out_next++;
    }
}

/* At a sample instant (or the start): update the memory, re-evaluate f, write rows at t. */
static int at_instant(pm3_ivp *s) {
    if (s->pb->sample_period_s > 0.0 && apply_update(s)) return PM3_EVAL_FAILED;
    if (rhs(s, s->t, s->x, s->f)) return PM3_EVAL_FAILED;
    write_outputs(s, s->t, 0.0, 1);
    return PM3_RUNNING;
}

static int step(pm3_ivp *s, double t_bound) {
    const pm3_problem *pb = s->pb;
    const int n = s->n;
    double min_step = 10.0 * fabs(nextafter(s->t, INFINITY) - s->t);
    double h_abs = s->h_abs, h_abs_old = s->h_abs_old, error_norm_old = s->error_norm_old;
    int have_old = s->have_old;
    double max_step = pb->max_step_s > 0.0 ? pb->max_step_s : INFINITY;
    if (h_abs > max_step) {
        h_abs = max_step;
        have_old = 0;
    } else if (h_abs < min_step) {
        h_abs = min_step;
        have_old = 0;
    }
    int rejected = 0, n_iter = 0;
    double rate = -1.0, error_norm = 0.0, h = 0.0, t_new = 0.0, safety = 0.9, h_proposal = h_abs;
    for (;;) {
        if (h_abs < min_step) return PM3_STEP_TOO_SMALL;
        t_new = s->t + h_abs;
        if (t_new >= t_bound) t_new = t_bound;
        h = t_new - s->t;
        h_abs = h;
        if (s->have_sol) { /* Newton start: the last collocation polynomial, extrapolated */
            for (int i = 0; i < 3; ++i) dense_point(s, (s->t + C[i] * h - s->t_old) / s->h_last, s->x, s->Z + i * n);
        } else {
            memset(s->Z, 0, sizeof(double) * 3 * n);
        }
        for (int a = 0; a < n; ++a) s->scale[a] = pb->atol[a] + fabs(s->x[a]) * pb->rtol;
        int converged = 0;
        for (;;) {
            if ((!s->lu_valid || fabs(h - s->lu_h) > 1e-9 * h) && factor(s, h)) {
                if (s->current_jac) break;
                if (jacobian(s, s->t, s->x, s->f)) return PM3_EVAL_FAILED;
                continue;
            }
            memcpy(s->ze, s->Z, sizeof(double) * 3 * n); /* keep the start for a retry */
            converged = newton(s, h, &n_iter, &rate);
            if (converged || s->current_jac) break;
            if (jacobian(s, s->t, s->x, s->f)) return PM3_EVAL_FAILED;
            s->lu_valid = 0;
            memcpy(s->Z, s->ze, sizeof(double) * 3 * n);
        }
        if (!converged) {
            h_abs *= 0.5;
            s->lu_valid = 0;
            rejected = 1;
            s->st.rejected++;
            continue;
        }
        /* error estimate: (MU_REAL/h - J)^-1 (f + Z^T E / h) */
        for (int a = 0; a < n; ++a) {
            s->cand[a] = s->x[a] + s->Z[2 * n + a];
            double ze = (E[0] * s->Z[a] + E[1] * s->Z[n + a] + E[2] * s->Z[2 * n + a]) / h;
            s->ze[a] = ze;
            s->err[a] = s->f[a] + ze;
        }
        solve_real(s->lu_real, n, s->piv_real, s->err);
        for (int a = 0; a < n; ++a) s->scale[a] = pb->atol[a] + fmax(fabs(s->x[a]), fabs(s->cand[a])) * pb->rtol;
        error_norm = rms(s->err, s->scale, n, 1);
        safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (double)(2 * NEWTON_MAXITER + n_iter);
        if (rejected && error_norm > 1.0) {
            for (int a = 0; a < n; ++a) s->xs[a] = s->x[a] + s->err[a];
            if (rhs(s, s->t, s->xs, s->fs) == 0) {
                for (int a = 0; a < n; ++a) s->err[a] = s->fs[a] + s->ze[a];
                solve_real(s->lu_real, n, s->piv_real, s->err);
                error_norm = rms(s->err, s->scale, n, 1);
            }
        }
        if (error_norm > 1.0) {
            double fac = predict_factor(h_abs, h_abs_old, have_old, error_norm, error_norm_old);
            h_abs *= fmax(MIN_FACTOR, safety * fac);
            s->lu_valid = 0;
            rejected = 1;
            s->st.rejected++;
            continue;
        }
        break;
    }
    int clipped = t_new == t_bound && h < h_proposal && !rejected;
    int recompute_jac = n_iter > 2 && rate > 1e-3;
    double fac = fmin(MAX_FACTOR, safety * predict_factor(h_abs, h_abs_old, have_old, error_norm, error_norm_old));
    if (!recompute_jac && fac < 1.2) fac = 1.0; /* keep h, and so the LU factors */
    if (recompute_jac) s->lu_valid = 0;         /* a new J; a new h is refactored when it is used */
    memcpy(s->xold, s->x, sizeof(double) * n); /* the step's start, for the dense output */
    memcpy(s->x, s->cand, sizeof(double) * n);
    memcpy(s->Zsol, s->Z, sizeof(double) * 3 * n);
    s->t_old = s->t;
    s->h_last = h;
    s->have_sol = 1;
    s->t = t_new;
    s->st.steps++;
    if (rhs(s, s->t, s->x, s->f)) return PM3_EVAL_FAILED;
    if (recompute_jac) {
        if (jacobian(s, s->t, s->x, s->f)) return PM3_EVAL_FAILED;
    } else {
        s->current_jac = 0;
    }
    s->h_abs_old = h_abs;
    s->error_norm_old = error_norm;
    s->have_old = 1;
    s->h_abs = h_abs * fac;
    /* a step shortened to end on a sample instant does not shrink the next one */
    if (clipped && s->h_abs < h_proposal) s->h_abs = h_proposal;
    write_outputs(s, s->t_old, h, 0);
    return PM3_RUNNING;
}

int pm3_ivp_advance(pm3_ivp *s, double t_until) {
    const pm3_problem *pb = s->pb;
    if (t_until > pb->t_stop_s) t_until = pb->t_stop_s;
    if (s->h_abs < 0.0) { /* first call: the instant at t = 0 */
        s->next_sample = next_breakpoint(s);
        int status = at_instant(s);
        if (status) return status;
        if (jacobian(s, s->t, s->x, s->f)) return PM3_EVAL_FAILED;
        s->h_abs = initial_step(s);
    }
    while (s->t < t_until) {
        if (pb->max_steps > 0 && s->st.steps >= pb->max_steps) return PM3_MAX_STEPS;
        if (pb->max_wall_time_s > 0.0 && wall_since(&s->start) >= pb->max_wall_time_s) return PM3_MAX_WALL_TIME;
        int status = step(s, s->next_sample);
        if (status) return status;
        if (s->t >= s->next_sample) {
            s->t = s->next_sample; /* exactly, so the instant's time is k*T */
            if (s->t >= pb->t_stop_s) {
                if (pb->sample_period_s > 0.0 &&
                    (double)(s->k_sample + 1) * pb->sample_period_s <= pb->t_stop_s * (1.0 + 1e-13)) {
                    s->k_sample++;
                    if (at_instant(s)) return PM3_EVAL_FAILED;
                }
                write_outputs(s, s->t, 0.0, 1);
                return PM3_DONE;
            }
            s->k_sample++;
            s->next_sample = next_breakpoint(s);
            if (at_instant(s)) return PM3_EVAL_FAILED;
        }
    }
    if (s->t >= pb->t_stop_s) {
        write_outputs(s, s->t, 0.0, 1);
        return PM3_DONE;
    }
    return PM3_RUNNING;
}
