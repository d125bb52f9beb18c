"""Shared fixtures: models are built once per test session (CasADi build ~0.5 s each)."""
from __future__ import annotations

import numpy as np
import pytest

from pm3rrr.study.ctrlmodel import ControllerModel
from pm3rrr.study.parameters import PlantParameters
from pm3rrr.study.plant import PlantModel, RigidModel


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
