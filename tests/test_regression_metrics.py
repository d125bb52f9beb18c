"""The system-layer engine reproduces the metrics recorded before it (tests/data/baseline_*.csv).

The baselines are the metrics of configs/paper.yaml and configs/ablations.yaml computed by the
engine before the system layer (symbolic whole-loop Jacobian, per-sample Newton FK).  The default
tolerances are accurate to about 6e-6, so agreement is required to 1e-5 relative; metrics that are
tiny against their signal's largest metric (an end-point error of 1e-7 m) are compared with an
absolute floor of 1e-5 of that largest value.
"""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run.batch import run_study

pytestmark = [pytest.mark.slow]

DATA = Path(__file__).parent / "data"
KEYS = ["variant", "signal", "metric", "direction"]


@pytest.mark.parametrize("name", ["paper", "ablations"])
def test_metrics_equal_the_recorded_baseline(name):
    study = load_study(f"configs/{name}.yaml")
    runs = run_study(study)
    assert all(r.status == "ok" for r in runs), [r.error for r in runs if r.status != "ok"]
    frame = pd.concat([r.timeseries for r in runs], ignore_index=True)
    ours = study_metrics(frame, study)[KEYS + ["value"]]
    base = pd.read_csv(DATA / f"baseline_metrics_{name}.csv")
    both = base.merge(ours, on=KEYS, suffixes=("_before", "_now"), how="left")
    assert both["value_now"].notna().all(), both[both["value_now"].isna()][KEYS]
    scale = both.groupby(["signal", "direction"])["value_before"].transform(lambda v: np.abs(v).max())
    diff = np.abs(both["value_now"] - both["value_before"])
    bound = 1e-5 * np.maximum(np.abs(both["value_before"]), 1e-2 * scale)
    bad = both[diff > bound]
    assert bad.empty, bad.assign(rel=(diff / np.abs(both["value_before"]))[diff > bound])
