"""The FMUs' fixed-step Radau IIA (fmu/c/radau5.c): order, Newton starts, extrapolation.

The C is compiled with a small driver and called through ctypes: a stiff linear system against its
exact solution, a nonlinear one with and without the extrapolated Newton start, and the
extrapolation itself on polynomials it must reproduce exactly.
"""

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

pytestmark = [
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]

C_DIR = Path(__file__).resolve().parents[1] / "fmu" / "c"

DRIVER = r"""
#include <stdlib.h>
#include "radau5.h"

static double A[4] = {-1e4, 0.0, 1.0, -1.0};  /* column-major: x1' = -1e4 x1 + x2, x2' = -x2 */
static int linear(void *ctx, double t, const double *x, double *f) {
    (void)ctx; (void)t; f[0] = A[0] * x[0] + A[2] * x[1]; f[1] = A[1] * x[0] + A[3] * x[1]; return 0; }
static int linear_jac(void *ctx, double t, const double *x, double *j) {
    (void)ctx; (void)t; (void)x; for (int k = 0; k < 4; ++k) j[k] = A[k]; return 0; }
static int vdp(void *ctx, double t, const double *x, double *f) {  /* Van der Pol, mu = 5 */
    (void)ctx; (void)t; f[0] = x[1]; f[1] = 5.0 * (1.0 - x[0] * x[0]) * x[1] - x[0]; return 0; }
static int vdp_jac(void *ctx, double t, const double *x, double *j) {
    (void)ctx; (void)t; j[0] = 0.0; j[1] = -10.0 * x[0] * x[1] - 1.0; j[2] = 1.0; j[3] = 5.0 * (1.0 - x[0] * x[0]);
    return 0; }

/* n_steps steps of h from x (2 states); returns the status; *iterations sums Newton iterations.
 * affine: the linear problem with RADAU_AFFINE, and the factored matrix reused after the first step */
int run(int problem, int n_steps, double h, int extrapolate, int affine, double *x, int *iterations) {
    RadauWork w;
    double *d = calloc(radau_doubles(2), sizeof(double)), z_last[6], z_start[6], nominal[2] = {1.0, 1.0};
    int *ints = calloc(radau_ints(2), sizeof(int)), rc = RADAU_OK, its;
    radau_bind(&w, 2, d, ints);
    *iterations = 0;
    for (int k = 0; k < n_steps && rc == RADAU_OK; ++k) {
        if (extrapolate && k > 0) radau_extrapolate(2, z_last, h, h, z_start);
        rc = radau_step(&w, problem ? vdp : linear, problem ? vdp_jac : linear_jac, NULL, k * h, h, x, nominal,
                        1e-10, 10, extrapolate && k > 0 ? z_start : NULL,
                        affine ? RADAU_AFFINE | (k > 0 ? RADAU_REUSE_MATRIX : 0) : 0, &its);
        *iterations += its;
        for (int i = 0; i < 6; ++i) z_last[i] = w.z[i];
    }
    free(d); free(ints);
    return rc;
}
"""


@pytest.fixture(scope="module")
def radau(tmp_path_factory):
    folder = tmp_path_factory.mktemp("radau")
    (folder / "driver.c").write_text(DRIVER)
    library = folder / "radau.so"
    subprocess.run(
        [
            "gcc",
            "-O2",
            "-shared",
            "-fPIC",
            f"-I{C_DIR}",
            str(folder / "driver.c"),
            str(C_DIR / "radau5.c"),
            "-o",
            str(library),
            "-lm",
        ],
        check=True,
    )
    lib = ctypes.CDLL(str(library))
    lib.run.argtypes = [
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_double,
        ctypes.c_int,
        ctypes.c_int,
        np.ctypeslib.ndpointer(np.float64, flags="C"),
        ctypes.POINTER(ctypes.c_int),
    ]
    lib.radau_extrapolate.argtypes = [
        ctypes.c_int,
        np.ctypeslib.ndpointer(np.float64, flags="C"),
        ctypes.c_double,
        ctypes.c_double,
        np.ctypeslib.ndpointer(np.float64, flags="C"),
    ]
    return lib


def _run(radau, problem, n_steps, h, extrapolate, x0, affine=0):
    x, its = np.array(x0, float), ctypes.c_int()
    assert radau.run(problem, n_steps, h, extrapolate, affine, x, ctypes.byref(its)) == 0
    return x, its.value


def test_stiff_linear_system_is_exact_to_fifth_order_and_costs_one_iteration_per_step(radau):
    a = np.array([[-1e4, 1.0], [0.0, -1.0]])
    x0 = [1.0, 1.0]
    errors = []
    for n in (10, 20):
        x, its = _run(radau, 0, n, 1.0 / n, 1, x0)
        errors.append(np.abs(x - expm(a) @ x0).max())
        # a linear problem: one iteration, and a second one whenever the carried rate (grown each
        # step, Hairer's FACCON rule) must be re-measured
        assert its <= 1.25 * n + 1, (n, its)
    order = np.log2(errors[0] / errors[1])
    assert order > 4.5, errors  # order 5 on the smooth component; the stiff one is damped (L-stable)


def test_affine_problem_takes_one_iteration_with_the_matrix_factored_once(radau):
    """The controllers' observers are affine in their states with a constant Jacobian: one
    iteration per step, the factored matrix reused, and the same solution as iterating to
    convergence (to round-off)."""
    x0 = [1.0, 1.0]
    iterated, _ = _run(radau, 0, 200, 1e-3, 1, x0)
    affine, its = _run(radau, 0, 200, 1e-3, 1, x0, affine=1)
    assert its == 200
    np.testing.assert_allclose(affine, iterated, rtol=1e-12, atol=1e-15)


def test_extrapolated_start_saves_iterations_and_keeps_the_solution(radau):
    x0 = [2.0, 0.0]
    cold, its_cold = _run(radau, 1, 2000, 1e-3, 0, x0)
    warm, its_warm = _run(radau, 1, 2000, 1e-3, 1, x0)
    np.testing.assert_allclose(warm, cold, rtol=0, atol=1e-8)
    assert its_warm < 0.75 * its_cold, (its_warm, its_cold)


@pytest.mark.parametrize("ratio", [1.0, 0.5, 2.0])
def test_extrapolation_reproduces_cubics(radau, ratio):
    """Increments of x(t) = t + t^2 - 3 t^3 (h_last = 0.1) extrapolate exactly to the next step's stages."""
    c = np.array([(4 - np.sqrt(6)) / 10, (4 + np.sqrt(6)) / 10, 1.0])
    h_last, h = 0.1, 0.1 * ratio

    def x(t):
        return np.stack([t + t**2 - 3 * t**3, 2 * t**3])

    z_last = (x(c * h_last) - x(0.0)[:, None]).ravel(order="F")  # stage-major: z[i * n + a]
    start = np.zeros(6)
    radau.radau_extrapolate(2, z_last, h_last, h, start)
    want = (x(h_last + c * h) - x(h_last)[:, None]).ravel(order="F")
    np.testing.assert_allclose(start, want, rtol=0, atol=1e-14)
