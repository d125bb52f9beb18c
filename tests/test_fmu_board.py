"""The FMUs of a controller on a board (a study with ``implementation:``, docs/fmu.md "Sampled FMUs").

The controller FMU is the board system the engine runs, the closed-loop FMU the digital loop; both
update their memory at the instants k T only, T their parameter ``board_sample_period_s``.  Plant +
board FMUs co-simulated at the sample period, and the digital closed-loop FMU in fmpy (and libcosim)
at their defaults, reproduce the engine's digital run: metrics within 1e-6 relative.

Built once per module (two at a time): the ideal board (10 kHz, exact sensors) for bs and im and
its closed loop for bs, and a board with encoder, ADC, gauge noise, a torque limit that binds and a
one-sample delay for bs; the plant is the session's (the same model).
"""

from __future__ import annotations

import multiprocessing
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_support import LogCapture, fmu_dir, study

from pm3rrr.fmu import libcosim
from pm3rrr.fmu.build import build_fmu
from pm3rrr.fmu.check import BOARD_METRIC_TOLERANCE_PCT, cosim_check, pair_unsupported
from pm3rrr.fmu.comparison import metric_comparison
from pm3rrr.fmu.cosim import BOARD, Fmu, cosimulate, start, to_timeseries
from pm3rrr.fmu.importers import LOOP_RECORD, SAMPLED_ME_TOLERANCE
from pm3rrr.fmu.study_fmus import SAMPLE_PERIOD, board_definition, closedloop_definition, plant_definition
from pm3rrr.study.definitions.implementation import ImplementationSpec
from pm3rrr.study.run import batch, engine

pytestmark = [  # slow like every FMU module: the module's FMUs build in about a minute
    pytest.mark.slow,
    pytest.mark.fmu,
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]

RATE_HZ = 1e4
PERIOD_S = 1.0 / RATE_HZ
#: metrics within 1e-6 relative (diff_pct is in percent)
WITHIN_PCT = BOARD_METRIC_TOLERANCE_PCT
#: a board with every impairment: 17-bit encoder, backward-difference rate, 24-bit ADC, gauge noise
#: of 1 % of bs's peak curvature (0.23 1/m), a torque limit below bs's peak (66 N m), one sample delay
HARDWARE = {
    "sample_rate_hz": RATE_HZ,
    "delay_samples": 1,
    "noise_seed": 7,
    "encoder": {"counts_per_rev": 2**17},
    "velocity": {"estimate": "difference"},
    "gauges": {"noise_rms_per_m": 2e-3, "adc_bits": 24, "full_scale_per_m": 1.0},
    "actuators": {"torque_limit_nm": 45.0},
}
TORQUE_LIMIT_NM = 45.0


def _board_study(implementation: dict, variants: tuple[str, ...]):
    s = study()
    return s.model_copy(
        update={
            "implementation": ImplementationSpec.model_validate(implementation),
            "controllers": [c for c in s.controllers if c.name in variants],
        }
    )


@pytest.fixture(scope="module")
def ideal():
    return _board_study({"sample_rate_hz": RATE_HZ}, ("bs", "im"))


@pytest.fixture(scope="module")
def hardware():
    return _board_study(HARDWARE, ("bs",))


def _build(make, out: Path) -> None:
    build_fmu(make(), out)


@pytest.fixture(scope="module")
def built(ideal, hardware) -> dict[str, Path]:
    """The FMU folders: 'ideal' (plant, bs, im, closedloop_bs) and 'hardware' (plant, bs)."""
    from functools import partial

    root = Path(tempfile.mkdtemp(prefix="pm3rrr_test_board_fmu_"))
    dirs = {"ideal": root / "ideal", "hardware": root / "hardware"}
    jobs = [
        (partial(board_definition, ideal, ideal.controller("im")), dirs["ideal"]),  # the longest first
        (partial(closedloop_definition, ideal, ideal.controller("bs")), dirs["ideal"]),
        (partial(board_definition, ideal, ideal.controller("bs")), dirs["ideal"]),
        (partial(board_definition, hardware, hardware.controller("bs")), dirs["hardware"]),
    ]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        list(pool.map(_build, [j[0] for j in jobs], [j[1] for j in jobs]))
    for folder in dirs.values():  # the session's plant: the same model and stop time
        shutil.copy(fmu_dir() / "plant.fmu", folder / "plant.fmu")
    batch.compile_study(ideal, ["bs", "im"])  # a sampled engine run needs its compiled loop
    batch.compile_study(hardware, ["bs"])
    return dirs


def test_the_plant_fmu_of_a_board_study_is_the_papers():
    """The plant is continuous (no sample period); the copy the tests use is the same model."""
    s = _board_study({"sample_rate_hz": RATE_HZ}, ("bs",))
    board_plant, paper_plant = plant_definition(s), plant_definition(study())
    assert not board_plant.sampled and board_plant.sample_period_s is None
    assert [v.name for v in board_plant.parameters] == [v.name for v in paper_plant.parameters]
    assert [v.start for v in board_plant.parameters] == [v.start for v in paper_plant.parameters]


def test_board_fmus_declare_their_sample_period_and_validate(built):
    for path in (built["ideal"] / "bs.fmu", built["ideal"] / "closedloop_bs.fmu", built["hardware"] / "bs.fmu"):
        assert validate_fmu(str(path)) == [], path.name
        md = read_model_description(str(path))
        period = [v for v in md.modelVariables if v.name.split(".")[-1] == SAMPLE_PERIOD]
        assert len(period) == 1 and period[0].causality == "parameter" and period[0].variability == "fixed"
        assert float(period[0].start) == PERIOD_S
        assert Fmu.open(path).sample_period_s == PERIOD_S
    board = read_model_description(str(built["ideal"] / "bs.fmu"))
    assert board.numberOfContinuousStates == 0
    assert float(board.defaultExperiment.stepSize) == PERIOD_S  # a board's natural step
    # the held torque depends on the inputs at the instants only: set them before reading it
    command = next(u for u in board.outputs if u.variable.name == "command[1]")
    assert {"theta[1]", "theta_dot[1]", "eta_guess_x"} <= {v.name for v in command.dependencies}
    assert set(command.dependenciesKind) == {"discrete"}
    assert Fmu.open(built["ideal"] / "bs.fmu").on_board
    assert not Fmu.open(built["ideal"] / "closedloop_bs.fmu").on_board  # a loop, not a board to couple


def _board_instance(fmu: Fmu, inputs: dict[str, float]):
    inst = fmu.instantiate("board")
    start(inst, 0.1, inputs, fmu)
    return inst


def _home_inputs(fmu: Fmu) -> dict[str, float]:
    """The input start values (the plant at rest at the home pose; eta_guess its pose)."""
    return {v.name: float(v.start) for v in fmu.description.modelVariables if v.causality == "input"}


COMMAND = [f"command[{i}]" for i in (1, 2, 3)]
HELD_THETA = [f"theta_measured[{i}]" for i in (1, 2, 3)]


def test_a_board_samples_at_its_instants_and_holds_between_them(built):
    """Outputs change only at k T, from the inputs set at k T: a sub-period step holds them although
    the inputs moved; the samples are the inputs at the instant."""
    fmu = Fmu.open(built["ideal"] / "bs.fmu")
    home = _home_inputs(fmu)
    inst = _board_instance(fmu, home)
    try:
        theta = [f"theta[{i}]" for i in (1, 2, 3)]
        first = inst.getReal(fmu.vrs(HELD_THETA))
        np.testing.assert_array_equal(first, [home[n] for n in theta])  # sampled at t = 0
        moved = [home[n] + 1e-3 for n in theta]
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=PERIOD_S / 4)
        t = PERIOD_S / 4
        for _ in range(3):  # quarter-period steps to the instant T: the outputs hold, the inputs move
            inst.setReal(fmu.vrs(theta), moved)
            assert inst.getReal(fmu.vrs(HELD_THETA)) == first
            inst.doStep(currentCommunicationPoint=t, communicationStepSize=PERIOD_S / 4)
            t += PERIOD_S / 4
        assert inst.getReal(fmu.vrs(HELD_THETA)) == moved  # sampled at T
    finally:
        inst.freeInstance()


def test_inputs_set_again_at_an_instant_replace_its_samples(built):
    """A master may read the outputs at t_k, then set other inputs at t_k: the instant's update runs
    again from the memory before it, as if only the last inputs had been set."""
    fmu = Fmu.open(built["ideal"] / "bs.fmu")
    home = _home_inputs(fmu)
    other = dict(home, **{f"theta[{i}]": home[f"theta[{i}]"] + 2e-3 * i for i in (1, 2, 3)})
    record = fmu.vrs(COMMAND + HELD_THETA + [f"xf1_measured[{i}]" for i in (1, 2, 3)])
    a, b = _board_instance(fmu, home), _board_instance(fmu, home)
    try:
        for k in range(3):
            t = k * PERIOD_S
            a.getReal(record)  # samples the home inputs ...
            a.setReal(fmu.vrs(list(other)), list(other.values()))  # ... then these replace them
            b.setReal(fmu.vrs(list(other)), list(other.values()))
            assert a.getReal(record) == b.getReal(record)
            a.doStep(currentCommunicationPoint=t, communicationStepSize=PERIOD_S)
            b.doStep(currentCommunicationPoint=t, communicationStepSize=PERIOD_S)
            a.setReal(fmu.vrs(list(home)), list(home.values()))
            b.setReal(fmu.vrs(list(home)), list(home.values()))
    finally:
        a.freeInstance()
        b.freeInstance()


def test_a_long_step_updates_at_every_instant_inside_it(built):
    """One doStep over 2.5 periods runs the instants T and 2T inside it (and opens none at its end):
    the same memory as steps of one period with the same held inputs, then a half period."""
    fmu = Fmu.open(built["hardware"] / "bs.fmu")  # noise: every update draws new numbers
    home = _home_inputs(fmu)
    memory = [v.name for v in fmu.description.modelVariables if v.causality == "local"]
    one, many = _board_instance(fmu, home), _board_instance(fmu, home)
    try:
        one.doStep(currentCommunicationPoint=0.0, communicationStepSize=2.5 * PERIOD_S)
        for k in range(2):
            many.doStep(currentCommunicationPoint=k * PERIOD_S, communicationStepSize=PERIOD_S)
        many.doStep(currentCommunicationPoint=2 * PERIOD_S, communicationStepSize=0.5 * PERIOD_S)
        assert one.getReal(fmu.vrs(memory)) == many.getReal(fmu.vrs(memory))
        streams = fmu.vrs([n for n in memory if n.startswith("noise_stream")])
        fresh = _board_instance(fmu, home)
        try:  # and the memory did move: the streams drew three times (t = 0, T, 2T)
            assert fresh.getReal(streams) != one.getReal(streams)
        finally:
            fresh.freeInstance()
    finally:
        one.freeInstance()
        many.freeInstance()


def test_a_sample_period_that_is_not_positive_is_refused(built):
    fmu = Fmu.open(built["ideal"] / "bs.fmu")
    log = LogCapture()
    inst = fmu.instantiate("board", logger=log)
    try:
        inst.setupExperiment(startTime=0.0, stopTime=0.1)
        inst.enterInitializationMode()
        inst.setReal(fmu.vrs([SAMPLE_PERIOD]), [0.0])
        with pytest.raises(FMICallException):
            inst.exitInitializationMode()
        assert f"parameter {SAMPLE_PERIOD} = 0: a sample period must be positive" in log.text()
    finally:
        inst.freeInstance()


def test_a_board_is_not_coupled_with_an_extrapolated_torque(built, ideal):
    plant, board = Fmu.open(built["ideal"] / "plant.fmu"), Fmu.open(built["ideal"] / "bs.fmu")
    with pytest.raises(ValueError, match="its torque is held between instants"):
        cosimulate(plant, board, "bs", 1e-3, PERIOD_S, np.array([0.0]), torque_extrapolation=True)
    assert board.wiring() is BOARD


def test_a_pair_cosimulation_of_a_loop_with_a_filter_or_current_loop_is_skipped_naming_the_field():
    filtered = _board_study({"sample_rate_hz": RATE_HZ, "gauges": {"anti_alias_hz": 2000.0}}, ("bs",))
    lagged = _board_study({"sample_rate_hz": RATE_HZ, "actuators": {"current_loop_hz": 3000.0}}, ("bs",))
    assert "implementation.gauges.anti_alias_hz" in (pair_unsupported(filtered) or "")
    assert "implementation.actuators.current_loop_hz" in (pair_unsupported(lagged) or "")
    assert pair_unsupported(_board_study({"sample_rate_hz": RATE_HZ}, ("bs",))) is None
    assert pair_unsupported(study()) is None


@pytest.mark.parametrize("board, variants", [("ideal", ["bs", "im"]), ("hardware", ["bs"])])
def test_plant_and_board_fmus_at_the_sample_period_reproduce_the_engines_digital_run(
    built, ideal, hardware, board, variants
):
    """The project's master (sensors in, torque out, both step at T): every metric within 1e-6
    relative of the engine's digital run (`pm3rrr fmu check`'s board row)."""
    s = {"ideal": ideal, "hardware": hardware}[board]
    runs = {}

    def monolithic(study_, spec):
        runs[spec.name] = engine.run_variant(study_, spec)
        assert runs[spec.name].status == "ok", runs[spec.name].error
        return runs[spec.name].timeseries

    summary, metrics = cosim_check(s, built[board], variants, monolithic=monolithic)
    assert list(summary["coupling"]) == ["hold"] * len(variants)
    assert list(summary["step_s"]) == [PERIOD_S] * len(variants)
    assert (summary["status"] == "ok").all(), summary.to_string()
    worst = summary.set_index("variant")["max_metric_diff_pct"]
    assert (worst < WITHIN_PCT).all(), summary.to_string()
    assert summary["metrics_within_2pct"].all()
    assert len(metrics) > 20 * len(variants)
    if board == "hardware":  # the impairments act in the compared runs: the limit binds, the delay holds
        tau = runs["bs"].timeseries[[f"tau{i}_nm" for i in (1, 2, 3)]].to_numpy()
        assert np.abs(tau).max() == pytest.approx(TORQUE_LIMIT_NM, abs=1e-12)
        assert (np.abs(tau) >= TORQUE_LIMIT_NM - 1e-9).mean() > 0.05
        np.testing.assert_array_equal(tau[0], 0.0)  # delay 1: nothing computed before t = 0 is applied


def test_the_digital_closed_loop_fmu_in_fmpy_and_libcosim_reproduces_the_engine(built, ideal):
    """closedloop_bs.fmu at fmpy's defaults (Co-Simulation at its 1 ms step: ten instants a step,
    updated inside the step), in libcosim at 1 ms, and in Model Exchange (time events at k T, CVode at
    a tight tolerance) against the engine, on the FMU runs' sample times."""
    path = built["ideal"] / "closedloop_bs.fmu"
    mono = engine.run_variant(ideal, ideal.controller("bs")).timeseries
    result = simulate_fmu(str(path), output=LOOP_RECORD)
    assert float(result["time"][-1]) == pytest.approx(ideal.simulation.t_stop_s)
    run = to_timeseries(pd.DataFrame({k: result[k] for k in LOOP_RECORD}), np.asarray(result["time"]), "bs")
    assert metric_comparison(run, mono, ideal)["max_metric_diff_pct"] < WITHIN_PCT
    if libcosim.available():
        run = libcosim.closed_loop(path, "bs", 1e-3, ideal.simulation.t_stop_s)
        assert metric_comparison(run, mono, ideal)["max_metric_diff_pct"] < WITHIN_PCT
    result = simulate_fmu(
        str(path),
        fmi_type="ModelExchange",
        relative_tolerance=SAMPLED_ME_TOLERANCE,
        output_interval=1e-3,
        record_events=False,
        output=LOOP_RECORD,
    )
    run = to_timeseries(pd.DataFrame({k: result[k] for k in LOOP_RECORD}), np.asarray(result["time"]), "bs")
    # CVode's own error at rtol 1e-10 (restarted at every instant): 8e-7 relative on bs's elastic metrics
    assert metric_comparison(run, mono, ideal)["max_metric_diff_pct"] < 10 * WITHIN_PCT
