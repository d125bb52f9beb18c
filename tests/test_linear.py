"""Linearization: the plant's elastic frequencies, the nonlinear loop's small-signal response, the
120-degree symmetry of the mechanism, the loci and `pm3rrr analyze`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.model.modelinfo import model_info
from pm3rrr.study.model.plant import plant_system, rest_state
from pm3rrr.study.run import linear as L
from pm3rrr.study.systems.linear import control_name, linearize

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture(scope="module")
def study():
    return load_study(ROOT / "configs" / "paper.yaml")


@pytest.mark.parametrize("modes_per_link", [1, 2])
def test_linearized_plant_frequencies_equal_model_info(params, modes_per_link):
    """Open loop at rest at the home pose, torques zero: three zero-frequency rigid pairs and one
    undamped pair per elastic coordinate, at the frequencies `pm3rrr model info` gives (motors free)."""
    p = params.scaled(modes_per_link=modes_per_link)
    home = p.derived().home_pose
    lin = linearize(plant_system(p, home), 0.0, x=rest_state(home, modes_per_link), d=np.zeros(0))
    assert np.abs(lin.drift).max() == 0.0
    poles = lin.poles
    assert lin.state_space.nstates == 6 + 6 * modes_per_link
    elastic = np.sort(np.abs(poles[np.abs(poles) > 1.0]))
    assert np.abs(poles[np.abs(poles) <= 1.0]).max() < 1e-6  # six zero poles: the rigid body, motors free
    assert np.abs(poles[np.abs(poles) > 1.0].real).max() < 1e-6 * elastic.max()  # no damping in the plant
    expected = np.repeat(model_info(p)["frequencies_motors_free_hz"], 2)  # each as a conjugate pair
    np.testing.assert_allclose(elastic / (2 * np.pi), np.sort(expected), rtol=1e-9)
    assert lin.state_space.input_labels == ["tau[1]", "tau[2]", "tau[3]"]
    assert "elastic_x" in lin.state_space.output_labels


@pytest.mark.parametrize("variant", ["bs"])
def test_linear_torque_pulse_matches_nonlinear_to_second_order(study, variant):
    """A short torque pulse on motor 1 at rest at the home pose, taken as an impulse J [N m s] (the
    state jumps by B J): the nonlinear deviation from the equilibrium, integrated tightly, minus the
    linear response e^{At} B J shrinks as J squared, and its part odd in J as J cubed."""
    import scipy.linalg as sla

    from pm3rrr.study.run.engine import prepare_variant
    from pm3rrr.study.systems.solver import integrate

    spec = study.controller(variant)
    loop, _ = prepare_variant(L.held_study(study, L.pose_of(study, "home")), spec, compiled=False)
    lin = L.linearize_at_rest(study, spec)
    ss, kept = lin.state_space, lin.kept
    b = ss.B[:, ss.input_labels.index(control_name("actuator.disturbance[1]"))]
    x0 = loop.initial_state()
    n = x0.size
    times = np.linspace(0.0, 0.03, 61)  # more than one period of the slowest elastic mode
    typical = loop.system.typical_sizes
    impulse = 1e-4  # N m s: 0.05 N m for 2 ms, about 0.05 mm at the platform

    def nonlinear(j):
        start = x0 + np.bincount(kept, b * j, minlength=n)
        sol = integrate(
            loop.derivative,
            loop.jacobian,
            start,
            times[-1],
            method="Radau",
            t_eval=times,
            rtol=1e-10,
            atol=1e-12 * typical,
        )
        return sol.x - x0

    linear = np.array([np.bincount(kept, sla.expm(ss.A * t) @ b, minlength=n) for t in times]) * impulse
    deviation = {j: nonlinear(j) for j in (impulse, -impulse, 2 * impulse)}

    def size(v):
        return np.abs(v / typical).max()

    assert size(linear) > 1e-3  # well above the integration error
    second = {j: size(deviation[j] - (j / impulse) * linear) for j in (impulse, 2 * impulse)}
    assert second[impulse] < 1e-3 * size(linear)  # small signal: linear to 0.1 %
    assert 3.8 < second[2 * impulse] / second[impulse] < 4.2  # second order in the amplitude
    odd = size(0.5 * (deviation[impulse] - deviation[-impulse]) - linear)
    assert odd < 1e-2 * second[impulse]  # the even part gone, what is left is of third order


def _rotated(study, pose):
    """``pose`` rotated by 120 degrees about the base's centroid (the home pose): base joint i goes
    to base joint i + 1 and, since the platform's joints are 120 degrees apart too, platform joint i
    to platform joint i + 1 at the same platform angle phi."""
    home = study.plant.derived().home_pose
    c, s = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
    dx, dy = pose[0] - home[0], pose[1] - home[1]
    return np.array([home[0] + c * dx - s * dy, home[1] + s * dx + c * dy, pose[2]])


@pytest.mark.parametrize("variant", ["bs", "im"])
def test_poles_invariant_under_the_120_degree_symmetry(study, variant):
    """The mechanism is the same after a rotation by 120 degrees about the base's centroid (legs
    relabelled), so the closed loop at rest at an off-centre pose and at that pose rotated has the
    same poles; at the centroid itself two elastic modes coincide."""
    spec = study.controller(variant)
    home = study.plant.derived().home_pose
    pose = home + np.array([0.008, -0.005, 0.02])
    poles = []
    for p in (pose, _rotated(study, pose)):
        lin = L.linearize(L.loop_at_rest(study, spec, p), 0.0, outputs=L.LINEAR_OUTPUTS)
        assert np.abs(lin.drift).max() < 1e-9
        poles.append(lin.poles)
    scale = np.abs(poles[0]).max()
    assert np.abs(np.sort_complex(poles[0]) - np.sort_complex(poles[1])).max() < 1e-7 * scale
    modes = [m["frequency_hz"] for m in _elastic(study, variant)]
    assert modes[0] == pytest.approx(modes[1], rel=1e-7) and abs(modes[2] - modes[0]) > 1.0


def _elastic(study, variant):
    spec = study.controller(variant)
    lin = L.linearize_at_rest(study, spec)
    loop = L.loop_at_rest(study, spec, L.pose_of(study, "home"))
    rows = L.pole_table(lin, loop.system.typical_sizes, loop.system.state_names, study.plant.platform_radius_m)
    return [r.__dict__ for r in rows if r.group == "elastic"]


def test_elastic_modes_and_groups(study):
    """bs leaves the elastic modes nearly undamped near the free plant's frequencies (41.3, 53.8 Hz);
    every variant's elastic modes are three pairs and the observer's poles are the fast ones."""
    bs = _elastic(study, "bs")
    free = model_info(study.plant)["frequencies_motors_free_hz"]
    assert len(bs) == 3 and all(m["damping_ratio"] < 0.05 for m in bs)
    np.testing.assert_allclose([m["frequency_hz"] for m in bs], free, rtol=0.02)
    for variant in ("sp", "im"):
        modes = _elastic(study, variant)
        assert len(modes) == 3 and all(m["damping_ratio"] > 0.2 for m in modes)  # the fast control damps them


def test_locus_finds_the_crossing(study):
    """im's linearized loop loses stability as the links soften; the crossing is bracketed to 0.1 %."""
    spec = study.controller("im")
    locus = L.stiffness_locus(study, spec, list(np.logspace(0.0, -1.0, 6)))
    assert locus.max_real[0] < 0 and locus.crossing is not None
    k = next(i for i, r in enumerate(locus.max_real) if r >= 0)
    assert locus.values[k] <= locus.crossing < locus.values[k - 1]
    below = L.linearize_at_rest(L.with_stiffness_scale(study, locus.crossing * 1.002), spec)
    above = L.linearize_at_rest(L.with_stiffness_scale(study, locus.crossing), spec)
    assert L.max_real_pole(below) < 0 <= L.max_real_pole(above)


def test_analyze_command_writes_its_files(tmp_path):
    out = tmp_path / "an"
    result = runner.invoke(
        app,
        [
            "analyze",
            str(ROOT / "configs" / "paper.yaml"),
            "--variant",
            "bs",
            "--points",
            "5",
            "--at",
            "0.03",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    data = json.loads((out / "analysis.json").read_text())
    assert list(data["variants"]) == ["bs"] and data["variants"]["bs"]["states"] == 12
    assert "Elastic modes under each controller" in (out / "analysis.md").read_text()
    assert [a["t_s"] for a in data["variants"]["bs"]["along_trajectory"]] == [0.03]
    assert "Along the move" in (out / "analysis.md").read_text()
    assert (out / "figures" / "analysis_poles.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "args, words",
    [
        (["--points", "3"], "--points 3"),
        (["--variant", "nope"], "--variant 'nope'"),
        (["--margins", "/nonexistent"], "margins.parquet"),
        (["--at", "5.0"], "--at 5: a time along the run lies in [0, simulation.t_stop_s = 0.1] s"),
    ],
)
def test_analyze_bad_input_exits_2(tmp_path, args, words):
    result = runner.invoke(app, ["analyze", str(ROOT / "configs" / "paper.yaml"), "--out", str(tmp_path), *args])
    assert result.exit_code == 2 and words in result.output


def test_linearized_along_the_move(study):
    """At t = 0 the move has not begun (X_d and its derivatives are at rest), so the frozen-time
    linearization is the home pose's; mid-move the loop is not at rest (its drift is not zero)."""
    spec = study.controller("bs")
    start, mid = L.linearize_along(study, spec, [0.0, 0.03])
    home = L.linearize_at_rest(study, spec)
    assert np.abs(start.drift).max() < 1e-9 and np.abs(mid.drift).max() > 1e-3
    np.testing.assert_allclose(start.poles, home.poles, rtol=1e-9, atol=1e-9)
    assert abs(mid.t_s - 0.03) < 1e-12 and L.max_real_pole(mid) < 0
    with pytest.raises(L.LinearAnalysisError, match="t_stop_s"):
        L.linearize_along(study, spec, [study.simulation.t_stop_s + 1.0])
