"""Plant + controller FMUs co-simulated through fmpy against the monolithic engine."""

from __future__ import annotations

import numpy as np
import pytest
from fmu_support import TEST_VARIANT, fmu, study

from pm3rrr.fmu.check import COUPLINGS
from pm3rrr.fmu.comparison import metric_differences, trajectory_differences
from pm3rrr.fmu.cosim import cosimulate
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run.engine import run_variant

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]


@pytest.fixture(scope="module")
def short_study():
    """The paper study up to the end of the move (t_stop = t_d) to keep the test short."""
    s = study()
    return s.model_copy(update={"simulation": s.simulation.model_copy(update={"t_stop_s": s.trajectory.duration_s})})


@pytest.fixture(scope="module")
def monolithic(short_study):
    run = run_variant(short_study, short_study.controller(TEST_VARIANT))
    assert run.status == "ok", run.error
    return run.timeseries


def test_cosimulation_at_1e_5_matches_the_monolithic_run(short_study, monolithic):
    run = cosimulate(
        fmu("plant"),
        fmu(TEST_VARIANT),
        TEST_VARIANT,
        short_study.simulation.t_stop_s,
        1e-5,
        short_study.output_times(),
        **COUPLINGS["extrapolated_torque"],
    )
    assert len(run.timeseries) == len(monolithic)
    diffs = trajectory_differences(run.timeseries, monolithic)
    assert diffs["max_diff_pose_x_m"] < 5e-6 and diffs["max_diff_pose_y_m"] < 5e-6
    assert diffs["max_diff_tau_nm"] < 0.05
    metrics = metric_differences(study_metrics(run.timeseries, short_study), study_metrics(monolithic, short_study))
    assert len(metrics) == 28 and metrics["diff_pct"].max() < 2.0, metrics.sort_values("diff_pct").tail()
    # the torque the controller FMU computes is the engine's: tau0 + eps^2 tau2 + tauf
    ts = run.timeseries
    for i in (1, 2, 3):
        parts = ts[f"tau0_{i}_nm"] + ts[f"eps2_tau2_{i}_nm"] + ts[f"tauf_{i}_nm"]
        np.testing.assert_allclose(ts[f"tau{i}_nm"], parts, atol=1e-9)


def test_held_inputs_are_less_accurate_than_derivatives(short_study, monolithic):
    """Coupling matters: zero-order hold of the sensors is clearly worse than exact sensor derivatives."""
    errors = {}
    for coupling in ("hold", "sensor_derivatives"):
        run = cosimulate(
            fmu("plant"),
            fmu(TEST_VARIANT),
            TEST_VARIANT,
            short_study.simulation.t_stop_s,
            5e-5,
            short_study.output_times(),
            **COUPLINGS[coupling],
        )
        errors[coupling] = trajectory_differences(run.timeseries, monolithic)["max_diff_pose_x_m"]
    assert errors["sensor_derivatives"] < 0.2 * errors["hold"]
