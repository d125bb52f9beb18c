"""Shared fixtures: models are built once per test session (CasADi build ~0.5 s each).

The function cache goes to a folder of this test session unless PM3RRR_CACHE_DIR is set, so the
tests never write into a user's ~/.cache (and always exercise the build as well as the load)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import numpy as np
import pytest

if "PM3RRR_CACHE_DIR" not in os.environ:  # before any model is built (subprocesses inherit it)
    os.environ["PM3RRR_CACHE_DIR"] = tempfile.mkdtemp(prefix="pm3rrr-test-cache-")
    atexit.register(shutil.rmtree, os.environ["PM3RRR_CACHE_DIR"], ignore_errors=True)

from pm3rrr.study.model.ctrlmodel import ControllerModel
from pm3rrr.study.model.parameters import PlantParameters
from pm3rrr.study.model.plant import PlantModel, RigidModel


@pytest.fixture(scope="session")
def params() -> PlantParameters:
    return PlantParameters()


@pytest.fixture(scope="session")
def plant(params) -> PlantModel:
    return PlantModel(params)


@pytest.fixture(scope="session")
def rigid(params) -> RigidModel:
    return RigidModel(params)


@pytest.fixture(scope="session")
def ctrl_model(params) -> ControllerModel:
    return ControllerModel(params)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
