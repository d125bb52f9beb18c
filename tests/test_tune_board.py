"""Tuning on a board: the plants under several gauge-noise seeds, the Kalman observer's process noise
as a tuned setting, the held-out plants (other draws, other seeds) and their summary."""

from __future__ import annotations

import math

import pytest
import yaml

from pm3rrr.study.definitions.study import StudyError, parse_study
from pm3rrr.study.sweep.task import SAMPLED_COLUMN
from pm3rrr.study.sweep.tune import gain_path, plan_tune, trial_study
from pm3rrr.study.sweep.validation import NOISE_SEED_FIELD, is_unstable, summarize


def board_tuning(**tune):
    data = yaml.safe_load(open("configs/tuned_board.yaml"))
    data["tune"]["robust"]["samples"] = 3
    data["tune"]["validate"]["samples"] = 5
    for key, value in tune.items():
        data["tune"][key] = value
    return data


def test_each_plant_runs_under_every_noise_seed_and_the_held_out_plants_are_others():
    plan = plan_tune(parse_study(board_tuning()))
    assert len(plan.plants) == 3 * 2
    assert [p[NOISE_SEED_FIELD] for p in plan.plants] == [1.0, 2.0] * 3  # implementation.noise_seed + j
    draws = {tuple(v for k, v in p.items() if k != NOISE_SEED_FIELD) for p in plan.plants}
    assert len(draws) == 3
    held = plan.validation
    assert len(held) == 5 and [p[NOISE_SEED_FIELD] for p in held] == [7001.0, 7002.0, 7003.0, 7004.0, 7005.0]
    assert not draws & {tuple(v for k, v in p.items() if k != NOISE_SEED_FIELD) for p in held}
    assert NOISE_SEED_FIELD in plan.fields
    study = trial_study(plan, {**held[2], gain_path("im_kalman", "kalman_process_noise"): 1.0e3}, 2)
    assert study.implementation.noise_seed == 7003
    assert study.controller("im_kalman").process_noise == 1.0e3


def test_the_board_tuning_refuses_what_would_mix_or_mean_nothing():
    data = board_tuning()
    data["tune"]["validate"]["seed"] = 0  # noise seeds 0 ... 4 hold the tuning's 1 and 2
    with pytest.raises(StudyError, match="validate.seed: the held-out plants' noise seeds 0 ... 4 include"):
        plan_tune(parse_study(data))
    data = board_tuning()
    data["tune"]["validate"]["seed"] = data["tune"]["robust"]["seed"]
    with pytest.raises(StudyError, match="tune.validate.seed: is robust.seed"):
        parse_study(data)
    data = board_tuning()
    data["tune"]["gains"]["im"] = {"kalman_process_noise": {"low": 1.0, "high": 10.0}}
    with pytest.raises(StudyError, match="tune.gains.im.kalman_process_noise: im has no Kalman observer"):
        parse_study(data)
    data = board_tuning()
    del data["tune"]["robust"]
    with pytest.raises(StudyError, match="tune.validate: draws its plants from tune.robust.fields"):
        parse_study(data)
    data = board_tuning()
    data["tune"]["robust"]["noise_seeds"] = True
    with pytest.raises(StudyError, match="noise_seeds"):
        parse_study(data)


def test_the_held_out_summary_counts_a_failed_run_and_an_eigenvalue_outside_the_circle_as_unstable():
    rows = [
        {"status": "ok", SAMPLED_COLUMN: 0.99, "tracking_mean_translation_m": 1.0},
        {"status": "ok", SAMPLED_COLUMN: 1.001, "tracking_mean_translation_m": 3.0},
        {"status": "failed", "reason": "solver"},
        {"status": "ok", SAMPLED_COLUMN: 0.98, "tracking_mean_translation_m": 2.0},
    ]
    assert [is_unstable(r) for r in rows] == [False, True, True, False]
    summary = summarize(rows, 50.0)
    assert summary["unstable_fraction"] == 0.5 and summary["failed"] == 1
    assert summary["metrics"]["tracking_mean_translation_m"] == {"mean": 2.0, "percentile": 2.0}
    assert summary["spectral_radius_max"] == 1.001
    assert math.isnan(summarize([], 95.0)["unstable_fraction"])


def test_tune_md_names_the_winner_of_each_contest_on_the_held_out_plants():
    from pm3rrr.study.report.tunereport import validation_lines

    def summary(tracking, elastic, noise, unstable=0.0):
        metrics = {
            "tracking_mean_translation_m": {"mean": tracking, "percentile": 2 * tracking},
            "elastic_mean_translation_m": {"mean": elastic, "percentile": 2 * elastic},
            "torque_hf_rms_motors_nm": {"mean": noise, "percentile": 2 * noise},
        }
        return {
            "plants": 1000,
            "failed": 0,
            "unstable": int(unstable * 1000),
            "unstable_fraction": unstable,
            "spectral_radius_max": 0.999,
            "percentile": 95.0,
            "metrics": metrics,
        }

    data = {
        "tune": {"objectives": [{"tracking_mean_translation_m": 1.0}], "validate_on": {"samples": 1000, "seed": 7}},
        "board": {"sample_rate_hz": 4000},
        "validation": {
            "bs": summary(2e-3, 2e-3, 0.05),
            "im": summary(1e-3, 1.5e-3, 0.4, 0.01),
            "im_kalman": summary(1.2e-3, 1e-3, 0.3),
        },
    }
    text = "\n".join(validation_lines(data))
    assert "| tracking | **im** (1) | im_kalman (1.2): 16.7 % | 50.0 % |" in text
    assert "| vibration | **im_kalman** (1) | im (1.5): 33.3 % | 50.0 % |" in text
    assert "| torque noise | **bs** (0.05) | im_kalman (0.3): 83.3 % | – |" in text
    assert "| unstable fraction | 0.000 | 0.010 | 0.000 |" in text
    assert "1000 plants drawn from the robust section's fields with seed 7" in text
