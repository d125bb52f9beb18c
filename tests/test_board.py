"""The controllers on a controller board (issue: implementation: section; docs/board.md).

Each test runs the real sampled-data loop (compiled, the engine's integrator) of the paper's study
with a board, and checks one property against an independent computation: the plant between two
instants against scipy under the same constant torque, the quantizers' levels, the gauge noise
against numpy's reference generator and its statistics, the delay, the torque limit, determinism.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.sensors import gauge_noise, noise_streams, quantize
from pm3rrr.study.definitions.study import StudyError, load_yaml, parse_study
from pm3rrr.study.model.plant import plant_system
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run import batch, engine
from pm3rrr.study.run import columns as C

pytestmark = [
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]
LEGS3 = [1, 2, 3]


def board_study(implementation: dict, controllers=("bs",), **simulation):
    data = load_yaml("configs/paper.yaml")
    data["controllers"] = [c for c in data["controllers"] if c["name"] in controllers]
    data["comparisons"] = []
    data["implementation"] = implementation
    data["simulation"].update(simulation)
    return parse_study(data)


def board_run(study, name="bs"):
    batch.compile_study(study, [name])
    run = engine.run_variant(study, study.controller(name))
    assert run.status == "ok", run.error
    assert run.evaluation == "radau5/compiled"
    return run


def at_instants(frame, rate_hz: float):
    """The rows of the time series at the sample instants (the output grid holds them)."""
    t = frame["t_s"].to_numpy()
    k = np.rint(t * rate_hz)
    return frame[np.abs(t * rate_hz - k) < 1e-6]


def test_the_plant_between_two_instants_is_the_continuous_plant_under_the_held_torque():
    """From the loop's state at t_k, scipy's Radau on the plant alone with the held command constant
    reaches the loop's state at t_k+1."""
    rate = 2000.0
    study = board_study({"sample_rate_hz": rate}, rtol=1e-10)
    spec = study.controller("bs")
    batch.compile_study(study, ["bs"])
    loop, _ = engine.prepare_variant(study, spec)
    instants = np.arange(0, 41) / rate
    traj = engine.solve_loop(study, loop, instants, "radau5", sample_period_s=1 / rate)
    plant = plant_system(study.plant, study.trajectory.build().start)
    # the rows at instants hold the memory after the update: the command held over the next period
    at = [s.name for s in loop.system.memory].index("controller.held.command[1]")
    dynamics = plant.system.functions["dynamics"]
    for k in (3, 17, 33):
        tau = traj.d[k][at : at + 3]
        assert np.abs(tau).max() > 1e-3  # a torque that moves the plant
        n_plant = plant.system.n_states
        sol = solve_ivp(
            lambda t, x, tau=tau: np.asarray(dynamics(t, x, tau, plant.values, np.zeros(0))[0]).ravel(),
            (traj.t[k], traj.t[k + 1]),
            traj.x[k][:n_plant],
            method="Radau",
            rtol=1e-11,
            atol=1e-13 * plant.system.typical_sizes,
        )
        scale = np.maximum(np.abs(traj.x[k + 1][:n_plant]), 1e-6 * plant.system.typical_sizes)
        assert np.max(np.abs(sol.y[:, -1] - traj.x[k + 1][:n_plant]) / scale) < 1e-6


@pytest.fixture(scope="module")
def sensed():
    """bs on a board with a coarse encoder, a coarse ADC, gauge noise and the filtered velocity."""
    implementation = {
        "sample_rate_hz": 5000,
        "noise_seed": 7,
        "encoder": {"counts_per_rev": 4096},
        "velocity": {"estimate": "filtered", "cutoff_hz": 800},
        "gauges": {"noise_rms_per_m": 2e-3, "adc_bits": 12, "full_scale_per_m": 0.2},
    }
    study = board_study(implementation)
    return study, board_run(study)


def test_the_encoder_and_the_adc_read_exact_levels_and_the_adc_clips(sensed):
    study, run = sensed
    frame = at_instants(run.timeseries, 5000.0)
    board = study.implementation
    enc_step = 2 * np.pi / (4096 * study.plant.reduction_ratio)
    theta = frame[C.leg_columns("theta_measured", "rad")].to_numpy()
    np.testing.assert_array_equal(theta, enc_step * np.round(theta / enc_step))
    true_theta = frame[C.leg_columns("theta", "rad")].to_numpy()
    np.testing.assert_array_equal(theta, quantize(true_theta, enc_step))  # the nearest level
    adc_step = 2 * board.gauges.full_scale_per_m / 2**12
    m = frame[C.leg_columns("curvature_measured", "per_m")].to_numpy()
    np.testing.assert_array_equal(m, adc_step * np.round(m / adc_step))
    assert m.min() >= -0.2 and m.max() <= 0.2 - adc_step
    assert np.any(m == 0.2 - adc_step) or np.any(m == -0.2)  # bs bends its links beyond 0.2 1/m: clipped
    true_m = frame[C.leg_columns("curvature", "per_m")].to_numpy()
    inside = np.abs(true_m) < 0.15
    assert np.abs(m - true_m)[inside].max() < 5 * 2e-3 + adc_step  # the noise, a few sigma


def test_the_velocity_is_the_filtered_backward_difference_of_the_encoder(sensed):
    study, run = sensed
    frame = at_instants(run.timeseries, 5000.0)
    theta = frame[C.leg_columns("theta_measured", "rad")].to_numpy()
    rate = frame[C.leg_columns("theta_dot_measured", "rad_s")].to_numpy()
    a = np.exp(-2 * np.pi * 800 / 5000)
    v = np.zeros(3)
    for k in range(1, len(theta)):
        v = a * v + (1 - a) * (theta[k] - theta[k - 1]) * 5000
        np.testing.assert_allclose(rate[k], v, rtol=1e-12, atol=1e-12)


def test_the_gauge_noise_is_the_seeded_generator_and_white_with_the_stated_rms():
    """The board's noise (reading minus true curvature, no ADC) is the numpy reference generator's
    to rounding, and over 10^5 draws it is N(0, 1): its RMS within 1 %, its lags uncorrelated."""
    rate, sigma = 10000.0, 1e-3
    study = board_study({"sample_rate_hz": rate, "noise_seed": 3, "gauges": {"noise_rms_per_m": sigma}})
    frame = at_instants(board_run(study).timeseries, rate)
    got = (
        frame[C.leg_columns("curvature_measured", "per_m")].to_numpy()
        - frame[C.leg_columns("curvature", "per_m")].to_numpy()
    )
    want = sigma * gauge_noise(noise_streams(3), len(frame))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    draws = gauge_noise(noise_streams(11), 100_000)
    assert abs(np.sqrt(np.mean(draws**2)) - 1.0) < 0.01
    assert np.abs(draws.mean(axis=0)).max() < 4 / np.sqrt(len(draws))
    for lag in range(1, 21):
        r = np.mean(draws[lag:] * draws[:-lag], axis=0)
        assert np.abs(r).max() < 4.5 / np.sqrt(len(draws))
    cross = np.corrcoef(draws.T)[np.triu_indices(3, 1)]
    assert np.abs(cross).max() < 4.5 / np.sqrt(len(draws))


def test_the_same_seed_gives_bit_identical_runs_and_another_seed_another_run():
    def run(seed):
        study = board_study(
            {"sample_rate_hz": 5000, "noise_seed": seed, "gauges": {"noise_rms_per_m": 1e-3}}, controllers=("sp",)
        )
        return board_run(study, "sp").timeseries

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a.drop(columns="variant").to_numpy(), b.drop(columns="variant").to_numpy())
    assert not np.array_equal(a["tau1_nm"].to_numpy(), c["tau1_nm"].to_numpy())


def test_a_one_sample_delay_applies_the_last_instants_torque_and_the_limit_holds():
    """delay_samples 1: the torque applied over [t_k, t_k+1) is the law's torque of t_k-1, limited;
    the applied torque never exceeds the limit, and the time at the limit is counted.  3 kHz does not
    divide the 1e-4 s output step: the rows between instants hold the last instant's values."""
    rate, limit = 3000.0, 20.0
    study = board_study({"sample_rate_hz": rate, "delay_samples": 1, "actuators": {"torque_limit_nm": limit}})
    run = board_run(study)
    ts = run.timeseries
    t = ts["t_s"].to_numpy()
    law = ts[C.leg_columns("tau_law", "nm")].to_numpy()
    applied = ts[C.leg_columns("tau", "nm")].to_numpy()
    instant = np.floor(t * rate + 1e-9)  # the last instant at or before each row
    last_of = {int(k): i for i, k in enumerate(instant)}  # the last row after each instant
    first = {int(k): i for i, k in reversed(list(enumerate(instant)))}
    checked = 0
    for k in range(1, int(instant.max())):
        if k in first and k - 1 in last_of:
            np.testing.assert_array_equal(applied[first[k]], np.clip(law[last_of[k - 1]], -limit, limit))
            checked += 1
    assert checked > 200
    assert np.abs(applied).max() <= limit
    assert np.abs(law).max() > limit  # the law asks for more than the motors give
    metrics = study_metrics(ts, study)
    share = metrics[(metrics.signal == "torque") & (metrics.metric == "saturated_fraction")]["value"]
    assert share.max() > 0
    assert share.max() == pytest.approx(np.mean(np.abs(law) > limit, axis=0).max())


def test_the_current_loop_lags_the_command_and_the_anti_alias_filter_the_gauges():
    """With a current loop, the torque is the command through a first-order lag: over one period of a
    held command c, tau(t) = c + (tau_k - c) e^(-2 pi f (t - t_k)); the anti-alias filter turns the
    gauge's reading smoother than the gauge."""
    rate, f_c = 2000.0, 500.0
    study = board_study(
        {"sample_rate_hz": rate, "actuators": {"current_loop_hz": f_c}, "gauges": {"anti_alias_hz": 300}}
    )
    ts = board_run(study).timeseries
    t = ts["t_s"].to_numpy()
    command = ts[C.leg_columns("tau_command", "nm")].to_numpy()
    tau = ts[C.leg_columns("tau", "nm")].to_numpy()
    k = np.floor(t * rate + 1e-9)
    for start in (40, 80, 160):  # rows at instants (every 5th row at 2 kHz on a 1e-4 s grid)
        i0 = start * 5
        assert k[i0] == start and k[i0 + 4] == start
        c = command[i0]
        decay = np.exp(-2 * np.pi * f_c * (t[i0 : i0 + 5] - t[i0]))
        np.testing.assert_allclose(tau[i0 : i0 + 5], c + (tau[i0] - c) * decay[:, None], rtol=1e-5, atol=1e-5)
    raw = ts[C.leg_columns("curvature", "per_m")].to_numpy()
    read = ts[C.leg_columns("curvature_measured", "per_m")].to_numpy()
    assert np.abs(read).max() < np.abs(raw).max()  # the 38-54 Hz modes pass, attenuated and delayed


@pytest.mark.parametrize(
    "change, field",
    [
        ({"sample_rate_hz": 0}, "implementation.sample_rate_hz"),
        ({"sample_rate_hz": -1000}, "implementation.sample_rate_hz"),
        ({"delay_samples": 2}, "implementation.delay_samples"),
        ({"gauges": {"noise_rms_per_m": -1e-3}}, "implementation.gauges.noise_rms_per_m"),
        ({"actuators": {"torque_limit_nm": -5}}, "implementation.actuators.torque_limit_nm"),
        ({"actuators": {"torque_limit_nm": 0}}, "implementation.actuators.torque_limit_nm"),
        ({"gauges": {"adc_bits": 16}}, "full_scale_per_m"),
        ({"velocity": {"estimate": "filtered"}}, "cutoff_hz"),
        ({"sample_rate_hz": 5e6}, "implementation.sample_rate_hz"),  # more instants than solver steps
        ({"observer_discretization": "rk4"}, "implementation.observer_discretization"),
    ],
)
def test_bad_board_values_exit_2_naming_the_field(tmp_path, change, field):
    data = load_yaml("configs/paper.yaml")
    data["implementation"] = {"sample_rate_hz": 4000, **change}
    path = tmp_path / "board.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(StudyError) as err:
        parse_study(data, path)
    assert field in str(err.value) and "Fix:" in str(err.value)
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and field in result.output
    assert not (tmp_path / "out").exists()


def test_a_discretization_per_variant_needs_a_board():
    data = load_yaml("configs/paper.yaml")
    data["controllers"][2]["observer_discretization"] = "tustin"
    with pytest.raises(StudyError, match="controllers.2.observer_discretization"):
        parse_study(data)


def test_a_study_without_implementation_keeps_its_hash_and_its_continuous_loop():
    paper = parse_study(load_yaml("configs/paper.yaml"))
    assert paper.digest() == "c808fb71aabdf1df2f198dfaa8806080fbe9466d0461776249a811c0ea077d25"
    loop = closed_loop_system(paper, paper.controller("im"))
    assert loop.system.n_memory == 0 and loop.system.name == "loop_im"


def test_pm3rrr_run_of_a_board_study_writes_the_boards_columns_metrics_log_and_report_section(tmp_path):
    import json

    import jsonschema
    import pandas as pd
    from mcap.reader import make_reader

    data = load_yaml("configs/digital.yaml")
    data["controllers"] = [c for c in data["controllers"] if c["name"] in ("bs", "sp")]
    data["comparisons"] = [{"better": "sp", "baseline": "bs"}]
    path = tmp_path / "board.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    ts = pd.read_parquet(out / "timeseries.parquet")
    assert list(ts.columns) == C.timeseries_columns(board=True)
    from helpers import undocumented_columns

    assert undocumented_columns(ts.columns) == []  # docs/results.md names every column written
    metrics = pd.read_parquet(out / "metrics.parquet")
    board_rows = metrics[metrics.signal.isin(["torque", "observer"])]
    assert set(board_rows.metric) == {"hf_rms", "saturated_fraction", "estimation_rms"}
    assert board_rows[(board_rows.variant == "sp") & (board_rows.metric == "estimation_rms")]["value"].gt(0).all()
    report = (out / "report.md").read_text()
    assert "## On a controller board" in report and "figures/board.png" in report and "4000 Hz" in report
    with open(out / "sp.mcap", "rb") as stream:
        reader = make_reader(stream)
        schemas = {
            c.topic: json.loads(reader.get_summary().schemas[c.schema_id].data)
            for c in reader.get_summary().channels.values()
        }
        assert "/board" in schemas
        count = 0
        for _, channel, message in reader.iter_messages(topics=["/board"]):
            jsonschema.validate(json.loads(message.data), schemas[channel.topic])
            count += 1
    assert count == len(ts[ts.variant == "sp"])
