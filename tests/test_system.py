"""The system layer: wiring by port name, the chain-rule Jacobian, the cache, compiled systems."""

import json

import casadi as ca
import numpy as np
import pytest
from helpers import central_difference

from pm3rrr.study.systems import cache, compiler
from pm3rrr.study.systems.connect import connect
from pm3rrr.study.systems.derived import jacobian_function
from pm3rrr.study.systems.system import Signal, System, make_system_functions, vector_port


def _mass_spring(name, k):
    """x = (position, velocity); input force; outputs position (no feedthrough)."""

    def build():
        t, x, u, p, d = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 1), ca.SX.sym("d", 0)
        return make_system_functions(
            name, (t, x, u, p, d), ca.vertcat(x[1], -p[0] * x[0] + u[0]), x[0:1], feedthrough=False
        )

    return System(
        name,
        (Signal("pos", "m"), Signal("vel", "m/s")),
        (vector_port("force", "N", "force", 1),),
        (vector_port("position", "m", "position", 1),),
        (Signal("k", "N/m"),),
        {"k": k},
        build,
        feedthrough=False,
    )


def _nonlinear_controller():
    """u = -tanh(3 y) - x_c^2, x_c' = y - x_c (feedthrough)."""

    def build():
        t, x, u, p, d = ca.SX.sym("t"), ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 0), ca.SX.sym("d", 0)
        return make_system_functions("ctrl", (t, x, u, p, d), u - x, -ca.tanh(3 * u) - x**2)

    return System(
        "ctrl",
        (Signal("integral"),),
        (vector_port("measured", "m", "y", 1),),
        (vector_port("force", "N", "u", 1),),
        (),
        {"ctrl": 1},
        build,
    )


def _loop():
    return connect(
        "toy",
        {"plant": _mass_spring("plant", 1), "controller": _nonlinear_controller()},
        {"controller.measured": "plant.position", "plant.force": "controller.force"},
    )


def test_connect_wires_by_name_and_its_chain_rule_jacobian_equals_finite_differences():
    loop = _loop()
    dyn, jac = loop.functions["dynamics"], loop.functions["state_jacobian"]
    np.testing.assert_array_equal(
        np.array(loop.functions["derivative"](0.0, [0.3, -0.2, 0.1], [], [2.0], [])),
        np.array(dyn(0.0, [0.3, -0.2, 0.1], [], [2.0], [])[0]),
    )
    x, p = np.array([0.3, -0.2, 0.1]), np.array([2.0])
    xdot = np.array(dyn(0.0, x, np.zeros(0), p, [])[0]).ravel()
    force = -np.tanh(3 * 0.3) - 0.1**2
    np.testing.assert_allclose(xdot, [-0.2, -2.0 * 0.3 + force, 0.3 - 0.1], rtol=1e-14)
    exact = np.array(jac(0.0, x, np.zeros(0), p, [])[0])
    fd = central_difference(lambda z: np.array(dyn(0.0, z, np.zeros(0), p, [])[0]).ravel(), x)
    np.testing.assert_allclose(exact, fd, rtol=1e-7, atol=1e-9)
    assert loop.state_names == ("plant.pos", "plant.vel", "controller.integral")
    assert loop.output_names == ["plant.position", "controller.force"]


def test_unknown_ports_and_algebraic_loops_are_refused():
    with pytest.raises(KeyError, match="no input port 'speed'"):
        connect(
            "bad",
            {"plant": _mass_spring("plant", 1), "controller": _nonlinear_controller()},
            {"controller.speed": "plant.position"},
        )
    a, b = _nonlinear_controller(), _nonlinear_controller()
    with pytest.raises(ValueError, match="algebraic loop"):
        connect("loop", {"a": a, "b": b}, {"a.measured": "b.force", "b.measured": "a.force"})


def test_jacobian_function_selects_output_ports():
    ctrl = _nonlinear_controller()
    a, b, c, d = jacobian_function(ctrl, ("force",))(0.0, [0.2], [0.5], [], [])
    assert float(d) == pytest.approx(-3 / np.cosh(1.5) ** 2)
    assert float(c) == pytest.approx(-0.4)
    assert np.array(jacobian_function(ctrl, ())(0.0, [0.2], [0.5], [], [])[2]).shape == (0, 1)


def test_cached_parts_are_reused_and_corrupt_entries_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    builds = []

    def build():
        builds.append(1)
        return _mass_spring("plant", 1).functions

    first = cache.cached_parts("toy", {"k": 1}, build)
    again = cache.cached_parts("toy", {"k": 1}, build)
    assert len(builds) == 1  # the second call loaded the entry
    x, p = np.array([0.3, -0.2]), np.array([2.0])
    np.testing.assert_array_equal(
        np.array(again["dynamics"](0, x, [0.5], p, [])[0]), np.array(first["dynamics"](0, x, [0.5], p, [])[0])
    )
    (entry,) = [d for d in tmp_path.iterdir() if d.name.startswith("toy-")]
    assert set(json.loads((entry / "manifest.json").read_text())["files"]) == {"dynamics.casadi", "outputs.casadi"}
    blob = entry / "dynamics.casadi"
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte
    blob.write_bytes(bytes(data))
    cache.cached_parts("toy", {"k": 1}, build)
    assert len(builds) == 2  # rebuilt, not trusted
    (entry / "manifest.json").write_text("{")  # a torn manifest
    cache.cached_parts("toy", {"k": 1}, build)
    cache.cached_parts("toy", {"k": 2}, build)  # another key, another entry
    assert len(builds) == 4
    assert len([d for d in tmp_path.iterdir() if d.name.startswith("toy-")]) == 2


@pytest.mark.gcc
def test_compiled_dynamics_equal_the_interpreted_ones(tmp_path, monkeypatch):
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    loop = _loop()
    x, p = np.array([0.3, -0.2, 0.1]), np.array([2.0])
    report = compiler.compile_system(loop, p, x)
    assert report.c_lines > 0 and not report.already
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    loaded = compiler.load_functions(_loop())
    assert loaded.compiled and loaded.functions["dynamics"].class_name() == "External"
    rng = np.random.default_rng(5)
    for _ in range(5):
        z = rng.uniform(-1, 1, 3)
        np.testing.assert_array_equal(
            np.array(loaded.functions["derivative"](0.0, z, [], p, [])),
            np.array(loop.functions["dynamics"](0.0, z, [], p, [])[0]),
        )
        for got, want in zip(
            loaded.functions["dynamics"](0.0, z, [], p, []), loop.functions["dynamics"](0.0, z, [], p, [])
        ):
            np.testing.assert_array_equal(np.array(got), np.array(want))
    assert compiler.compile_system(_loop(), p, x).already


def test_compile_command_checks_its_variants_before_work():
    from typer.testing import CliRunner

    from pm3rrr.cli.main import app

    result = CliRunner().invoke(app, ["compile", "configs/paper.yaml", "--variant", "nope"])
    assert result.exit_code == 2
    assert "--variant 'nope' is not a controller" in result.output and "Fix: use one of" in result.output


def _other_loop():
    """Like :func:`_loop` but another system (its own name, so its own cache entry)."""
    return connect(
        "toy_other",
        {"plant": _mass_spring("plant", 1), "controller": _nonlinear_controller()},
        {"controller.measured": "plant.position", "plant.force": "controller.force"},
    )


def _replace(path, data: bytes):
    """Write ``path`` as a new file (a new inode): the process may still map the old library."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    tmp.replace(path)


def _fix_checksum(entry):
    manifest = json.loads((entry / "manifest.json").read_text())
    manifest["files"]["dynamics.so"] = cache.file_sha(entry / "dynamics.so")
    (entry / "manifest.json").write_text(json.dumps(manifest))


def test_a_truncated_library_whose_checksum_matches_is_refused_not_mapped(tmp_path, monkeypatch):
    """Issue 23, item 3: such a library crashed `pm3rrr run` with SIGBUS (rc -7, no message)."""
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    x, p = np.array([0.3, -0.2, 0.1]), np.array([2.0])
    compiler.compile_system(_loop(), p, x)
    entry = compiler.entry_dir(_loop())
    library = entry / "dynamics.so"
    assert cache.library_problem(library) is None
    data = library.read_bytes()
    _replace(library, data[: len(data) // 2])
    _fix_checksum(entry)
    assert "truncated" in cache.library_problem(library)
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    with pytest.warns(cache.CacheWarning, match=r"dynamics.so is passed over: .*truncated.*interpreted"):
        loaded = compiler.load_functions(_loop())
    assert not loaded.compiled
    _replace(library, b"#!/bin/sh\n" + data[10:])  # not an ELF file at all
    _fix_checksum(entry)
    assert cache.library_problem(library) == "not an ELF file"


def test_a_library_copied_from_another_entry_is_refused(tmp_path, monkeypatch):
    """Issue 23, item 3: loop_sp's library copied into loop_bs's entry was loaded as bs."""
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    x, p = np.array([0.3, -0.2, 0.1]), np.array([2.0])
    compiler.compile_system(_loop(), p, x)
    compiler.compile_system(_other_loop(), p, x)
    mine, other = compiler.entry_dir(_loop()), compiler.entry_dir(_other_loop())
    assert compiler.library_identity(mine / "dynamics.so") == mine.name
    _replace(mine / "dynamics.so", (other / "dynamics.so").read_bytes())
    _fix_checksum(mine)
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    with pytest.warns(cache.CacheWarning, match=f"compiled for '{other.name}', not for this entry"):
        assert not compiler.is_compiled(_loop())
    (mine / "manifest.json").write_text((other / "manifest.json").read_text())  # the whole entry copied
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    with pytest.warns(cache.CacheWarning, match="its manifest was written for the entry"):
        assert not compiler.is_compiled(_loop())
    assert compiler.is_compiled(_other_loop())  # the original stays valid


def test_cached_model_info_is_checked_beyond_its_name(tmp_path, monkeypatch, params):
    """Issue 23, item 3: edited numbers were returned as they were; a file holding `123` gave an
    internal error (AttributeError)."""
    from pm3rrr.study.output import write

    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    first = write.cached_model_info(params)
    (path,) = tmp_path.glob("model_info-*.json")
    record = json.loads(path.read_text())
    assert record["model_info"] == first and len(record["sha256"]) == 64
    record["model_info"]["home_condition_number"] = 1.0e9  # edited, checksum left
    path.write_text(json.dumps(record))
    assert write.cached_model_info(params)["home_condition_number"] == first["home_condition_number"]
    for junk in ("123", "[1, 2]", '{"model_info": 5, "sha256": "x"}', "{"):
        path.write_text(junk)
        assert write.cached_model_info(params) == first
    assert json.loads(path.read_text())["model_info"] == first  # replaced by a whole record


@pytest.mark.slow
@pytest.mark.gcc
@pytest.mark.parametrize("modes", [1, 2, 3, 4])
@pytest.mark.parametrize("foreshortening", [False, True])
def test_compile_works_for_every_plant_the_loader_accepts(tmp_path, monkeypatch, modes, foreshortening):
    """`pm3rrr compile` on any plant structure: the check state is made for the loop's own states (it
    was a fixed 18-vector), and the library agrees with the interpreted loop there and elsewhere."""
    from pm3rrr.study.control.closedloop import closed_loop_system
    from pm3rrr.study.definitions.study import load_study
    from pm3rrr.study.run.batch import check_state, compile_study

    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiler, "_LIBRARIES", {})
    paper = load_study("configs/paper.yaml")
    study = paper.model_copy(update={"plant": paper.plant.scaled(modes_per_link=modes, foreshortening=foreshortening)})
    (report,) = compile_study(study, ["bs"])
    assert report.c_lines > 0 and not report.already
    loop = closed_loop_system(study, study.controller("bs"))
    assert loop.system.n_states == (6 + 6 * modes) + 6 and compiler.is_compiled(loop.system)  # plant, observer
    loaded = compiler.load_functions(loop.system)
    x = check_state(loop) * 1.01
    args = (0.03, x, np.zeros(loop.system.n_inputs), loop.values, [])
    for got, want in zip(loaded.functions["dynamics"](*args), loop.system.functions["dynamics"](*args)):
        np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-12, atol=1e-12)
