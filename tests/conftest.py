import json
from pathlib import Path

import pytest

from flexbee_opt import Effectiveness, FlexbeeParams, NozzleKinematics

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def params() -> FlexbeeParams:
    return FlexbeeParams()


@pytest.fixture(scope="session")
def kinematics(params) -> NozzleKinematics:
    return NozzleKinematics.from_params(params)


@pytest.fixture(scope="session")
def effectiveness(params) -> Effectiveness:
    return Effectiveness.from_params(params)


@pytest.fixture(scope="session")
def vectors() -> dict:
    """Independent values (docs/conventions.md section 9), computed outside the project's code."""
    return json.loads((DATA / "model_vectors.json").read_text())
