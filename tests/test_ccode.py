"""C written in chunks from SX functions (study/ccode.py): every operation, slot reuse, sparsity."""

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from pm3rrr.study.model.parameters import PlantParameters
from pm3rrr.study.model.plant import _plant_functions
from pm3rrr.study.systems import ccode, compiler
from pm3rrr.study.systems.compiler import C_FLAGS

pytestmark = [
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]


def _compiled(fn, tmp_path, chunk):
    source = tmp_path / f"{fn.name()}.c"
    source.write_text(ccode.function_source(fn, chunk=chunk))
    library = tmp_path / f"{fn.name()}.so"
    subprocess.run(["gcc", *C_FLAGS, "-shared", "-o", str(library), str(source), "-lm"], check=True)
    return ca.external(fn.name(), str(library))


def _every_operation():
    """One output per SX operation the writer knows, on arguments inside each domain."""
    a, b = ca.SX.sym("a"), ca.SX.sym("b")  # a in (0, 1), b in (1, 2)
    unary = [
        ca.exp(a),
        ca.log(a),
        ca.sqrt(a),
        a**2,
        2 * a,
        ca.sin(a),
        ca.cos(a),
        ca.tan(a),
        ca.asin(a),
        ca.acos(a),
        ca.atan(a),
        ca.floor(b),
        ca.ceil(b),
        ca.fabs(-a),
        ca.erf(a),
        1 / a,
        ca.sinh(a),
        ca.cosh(a),
        ca.tanh(a),
        ca.asinh(a),
        ca.acosh(b),
        ca.atanh(a),
        ca.log1p(a),
        ca.expm1(a),
        ca.sign(a - 0.5),
        ca.logic_not(a > 0.5),
        -a,
    ]
    binary = [
        a + b,
        a - b,
        a * b,
        a / b,
        a**b,
        a**3.5,
        a < b,
        a <= b,
        a == b,
        a != b,
        ca.logic_and(a > 0.2, b > 1.5),
        ca.logic_or(a > 0.9, b > 1.5),
        ca.fmod(b, a),
        ca.copysign(a, -b),
        ca.if_else(a > 0.5, b, 0),
        ca.fmin(a, b),
        ca.fmax(a, b),
        ca.atan2(a, b),
        ca.hypot(a, b),
    ]
    return ca.Function("every_op", [a, b], [ca.vertcat(*unary, *binary)])


@pytest.mark.parametrize("chunk", [1, 3, 10_000])
def test_every_operation_matches_the_interpreter(tmp_path, chunk):
    fn = _every_operation()
    lib = _compiled(fn, tmp_path, chunk)
    rng = np.random.default_rng(chunk)
    for a, b in zip(rng.uniform(0.01, 0.99, 20), rng.uniform(1.01, 1.99, 20)):
        want, got = np.array(fn(a, b)).ravel(), np.array(lib(a, b)).ravel()
        np.testing.assert_allclose(got, want, rtol=4e-16, atol=0)


def test_plant_dynamics_are_bit_identical_in_small_chunks(tmp_path):
    """Thousands of values cross chunk boundaries through reused work slots, in three units."""
    fn = _plant_functions()["dynamics"]
    assert fn.n_instructions() > 4000
    assert compiler.build_library(fn, tmp_path, "plant", units=3, chunk=200) > fn.n_instructions()
    assert not list(tmp_path.glob("*.c")) and not list(tmp_path.glob("*.o"))
    lib = ca.external(fn.name(), str(tmp_path / "plant.so"))
    rng = np.random.default_rng(3)
    p = np.r_[PlantParameters().to_vector(), 0.19, 0.11, 0.0]  # the physical vector, the initial pose
    for _ in range(3):
        x = np.r_[0.19, 0.11, 0.01, rng.uniform(-0.2, 0.2, 3), rng.uniform(-1, 1, 6)]
        u = rng.uniform(-3, 3, 3)
        for want, got in zip(fn(0.0, x, u, p, []), lib(0.0, x, u, p, [])):
            np.testing.assert_array_equal(np.array(got), np.array(want))
    assert lib.name_in() == fn.name_in() and lib.name_out() == fn.name_out()


def test_sparse_outputs_and_stop_diff_keep_their_meaning(tmp_path):
    z = ca.MX.sym("z", 3)
    fn = ca.Function("sparse", [z], [ca.diag(ca.sin(ca.stop_diff(z, 1)) * z[0]), ca.cos(z[1]) ** 2]).expand()
    lib = _compiled(fn, tmp_path, 2)
    assert lib.sparsity_out(0) == fn.sparsity_out(0)
    for want, got in zip(fn([0.3, 0.5, 0.7]), lib([0.3, 0.5, 0.7])):
        np.testing.assert_array_equal(np.array(got), np.array(want))


def test_stop_diff_of_a_slice_reads_the_sliced_elements(tmp_path):
    """stop_diff of a slice expands to a call of an ``FS`` function that selects from the whole input (the
    controllers' Newton start is stop_diff of the eta_guess slice of u): each copy reads its own element."""
    u = ca.MX.sym("u", 6)
    guess = ca.stop_diff(u[3:6], 1)
    fn = ca.Function("sliced", [u], [ca.sin(u[0:3]) * guess + guess[::-1]]).expand()
    assert "FS" in fn.get_function()
    lib = _compiled(fn, tmp_path, 2)
    for point in ([0.1, 0.2, 0.3, 4.0, 5.0, 6.0], [-1.0, 2.0, 0.5, 0.7, -0.2, 9.0]):
        np.testing.assert_array_equal(np.array(lib(point)), np.array(fn(point)))


def test_calls_of_written_functions_are_c_calls(tmp_path):
    """A never-inlined call (the FMUs' init calls their core) becomes a C call of the written
    callee, with its work after the caller's; unused outputs are not requested; a call's results
    cross chunk boundaries."""
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    inner = ca.Function(
        "inner", [x, y], [ca.sin(x) * y[0], ca.vertcat(ca.exp(x), y**2), x[1] * y[1]], {"never_inline": True}
    )
    a = ca.SX.sym("a", 3)
    first = inner(a, a[:2])
    second = inner(first[0] + 1, first[1][3:])  # its second output is not used
    outer = ca.Function("outer", [a], [first[0] * second[0] + second[2], first[1][3:]])
    assert outer.get_function() == ["inner"]
    for chunk in (1, 4, 1000):
        sources = [ccode.function_source(inner, chunk=2), ccode.function_source(outer, chunk=chunk)]
        files = []
        for k, text in enumerate(sources):
            files.append(tmp_path / f"unit{chunk}_{k}.c")
            files[-1].write_text(text)
        library = tmp_path / f"outer{chunk}.so"
        subprocess.run(["gcc", *C_FLAGS, "-shared", "-o", str(library), *map(str, files), "-lm"], check=True)
        lib = ca.external("outer", str(library))
        assert lib.sz_w() >= ca.external("inner", str(library)).sz_w()
        for value in ([0.3, 0.5, 0.7], [-1.0, 2.0, 0.1]):
            for want, got in zip(outer(value), lib(value)):
                np.testing.assert_array_equal(np.array(got), np.array(want))
