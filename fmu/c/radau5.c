/* Fixed-step 3-stage Radau IIA with simplified Newton (see radau5.h). */
#include "radau5.h"

#include <math.h>
#include <string.h>

#define SQ6 2.449489742783178098197284074705891391965947480656670128432692567

/* Butcher tableau of Radau IIA, s = 3 (Hairer & Wanner, Solving ODEs II, IV.5). */
static const double RADAU_C[3] = {(4.0 - SQ6) / 10.0, (4.0 + SQ6) / 10.0, 1.0};
static const double RADAU_A[3][3] = {
    {(88.0 - 7.0 * SQ6) / 360.0, (296.0 - 169.0 * SQ6) / 1800.0, (-2.0 + 3.0 * SQ6) / 225.0},
    {(296.0 + 169.0 * SQ6) / 1800.0, (88.0 + 7.0 * SQ6) / 360.0, (-2.0 - 3.0 * SQ6) / 225.0},
    {(16.0 - SQ6) / 36.0, (16.0 + SQ6) / 36.0, 1.0 / 9.0},
};

size_t radau_doubles(int n) { return (size_t)n * n + 9u * n * n + 3u * 3u * n + n; }
size_t radau_ints(int n) { return 3u * n; }

void radau_bind(RadauWork *w, int n, double *d, int *ints) {
    w->n = n;
    w->jac = d; d += (size_t)n * n;
    w->mat = d; d += 9u * n * n;
    w->z = d; d += 3u * n;
    w->dz = d; d += 3u * n;
    w->f = d; d += 3u * n;
    w->xs = d;
    w->piv = ints;
    w->eta = INFINITY;
}

void radau_bind_matrix(RadauWork *w, double *mat, int *piv) {
    w->mat = mat;
    w->piv = piv;
}

/* LU with partial pivoting of a row-major m x m matrix; returns 0, or 1 if singular. */
static int lu_factor(double *a, int m, int *piv) {
    for (int k = 0; k < m; ++k) {
        int p = k;
        double best = fabs(a[(size_t)k * m + k]);
        for (int i = k + 1; i < m; ++i) {
            double v = fabs(a[(size_t)i * m + k]);
            if (v > best) { best = v; p = i; }
        }
        if (!(best > 0.0) || !isfinite(best)) return 1;
        piv[k] = p;
        if (p != k) {
            for (int j = 0; j < m; ++j) {
                double tmp = a[(size_t)k * m + j];
                a[(size_t)k * m + j] = a[(size_t)p * m + j];
                a[(size_t)p * m + j] = tmp;
            }
        }
        double inv = 1.0 / a[(size_t)k * m + k];
        for (int i = k + 1; i < m; ++i) {
            double l = a[(size_t)i * m + k] * inv;
            a[(size_t)i * m + k] = l;
            if (l != 0.0)
                for (int j = k + 1; j < m; ++j) a[(size_t)i * m + j] -= l * a[(size_t)k * m + j];
        }
    }
    return 0;
}

/* Solve with the factors of lu_factor: rows were swapped whole (LAPACK convention, P A = L U), so
 * all interchanges are applied to b before the forward substitution. */
static void lu_solve(const double *a, int m, const int *piv, double *b) {
    for (int k = 0; k < m; ++k)
        if (piv[k] != k) { double t = b[k]; b[k] = b[piv[k]]; b[piv[k]] = t; }
    for (int k = 0; k < m; ++k)
        for (int i = k + 1; i < m; ++i) b[i] -= a[(size_t)i * m + k] * b[k];
    for (int k = m - 1; k >= 0; --k) {
        double s = b[k];
        for (int j = k + 1; j < m; ++j) s -= a[(size_t)k * m + j] * b[j];
        b[k] = s / a[(size_t)k * m + k];
    }
}

void radau_extrapolate(int n, const double *z_last, double h_last, double h, double *z_start) {
    static const double nodes[4] = {0.0, (4.0 - SQ6) / 10.0, (4.0 + SQ6) / 10.0, 1.0};
    for (int i = 0; i < 3; ++i) {
        double s = 1.0 + RADAU_C[i] * h / h_last, weight[3];
        for (int j = 1; j <= 3; ++j) { /* Lagrange basis of node j (node 0 carries the value 0) */
            double l = 1.0;
            for (int m = 0; m <= 3; ++m)
                if (m != j) l *= (s - nodes[m]) / (nodes[j] - nodes[m]);
            weight[j - 1] = l;
        }
        for (int a = 0; a < n; ++a)
            z_start[i * n + a] = weight[0] * z_last[a] + weight[1] * z_last[n + a] + weight[2] * z_last[2 * n + a]
                                 - z_last[2 * n + a];
    }
}

int radau_step(RadauWork *w, radau_rhs f, radau_jac jac, void *ctx, double t, double h, double *x,
               const double *nominal, double tol, int max_iterations, const double *z_start, int flags,
               int *iterations) {
    const int n = w->n, m = 3 * n;
    *iterations = 0;
    if (!(flags & RADAU_REUSE_MATRIX)) {
        if (jac(ctx, t, x, w->jac)) return RADAU_EVAL_FAILED;
        /* iteration matrix I - h (A kron J), row-major */
        for (int i = 0; i < 3; ++i)
            for (int a = 0; a < n; ++a) {
                double *row = w->mat + (size_t)(i * n + a) * m;
                for (int j = 0; j < 3; ++j)
                    for (int b = 0; b < n; ++b)
                        row[j * n + b] = (i == j && a == b ? 1.0 : 0.0) - h * RADAU_A[i][j] * w->jac[(size_t)b * n + a];
            }
        if (lu_factor(w->mat, m, w->piv)) return RADAU_NEWTON_FAILED;
    }
    if (z_start)
        memcpy(w->z, z_start, sizeof(double) * m);
    else
        memset(w->z, 0, sizeof(double) * m);
    double previous = INFINITY;
    /* the rate carried from the last step grows each step (Hairer's FACCON = max(FACCON, u)^0.8),
     * so a problem that turns more nonlinear is re-measured within a few steps */
    w->eta = pow(fmax(w->eta, 1e-16), 0.8);
    for (int k = 0; k < max_iterations; ++k) {
        *iterations = k + 1;
        for (int i = 0; i < 3; ++i) {
            for (int a = 0; a < n; ++a) w->xs[a] = x[a] + w->z[i * n + a];
            if (f(ctx, t + RADAU_C[i] * h, w->xs, w->f + i * n)) return RADAU_EVAL_FAILED;
        }
        /* residual G = Z - h (A kron I) F; Newton update solves M dz = -G */
        for (int i = 0; i < 3; ++i)
            for (int a = 0; a < n; ++a) {
                double s = w->z[i * n + a];
                for (int j = 0; j < 3; ++j) s -= h * RADAU_A[i][j] * w->f[j * n + a];
                w->dz[i * n + a] = -s;
            }
        lu_solve(w->mat, m, w->piv, w->dz);
        double norm = 0.0;
        for (int i = 0; i < 3; ++i)
            for (int a = 0; a < n; ++a) {
                double dz = w->dz[i * n + a];
                w->z[i * n + a] += dz;
                double r = fabs(dz) / (nominal[a] + fabs(x[a]));
                if (isnan(r)) return RADAU_EVAL_FAILED;
                if (r > norm) norm = r;
            }
        if (!isfinite(norm)) return RADAU_EVAL_FAILED;
        if (flags & RADAU_AFFINE) break; /* linear stage equations, exact matrix: solved */
        double eta = w->eta;
        if (k > 0) {
            double theta = norm / previous;
            if (theta >= 0.99) {
                /* not contracting: accept only if already at round-off level */
                if (norm < 1e3 * tol) break;
                return RADAU_NEWTON_FAILED;
            }
            eta = theta / (1.0 - theta);
        }
        if (eta * norm < tol || norm < 1e-6 * tol) {
            if (k > 0) w->eta = eta > 1e-16 ? eta : 1e-16;
            break;
        }
        previous = norm;
        if (k + 1 == max_iterations) return RADAU_NEWTON_FAILED;
    }
    for (int a = 0; a < n; ++a) x[a] += w->z[2 * n + a]; /* stiffly accurate: x1 = x0 + Z3 */
    return RADAU_OK;
}
