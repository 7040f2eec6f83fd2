"""One wrench model everywhere: plant, exact allocator and NMPC prediction agree, fan reaction torque included."""

import math

import numpy as np
import pytest

from flexbee_opt.allocation import forces_from_commands
from flexbee_opt.allocation.exact import ExactAllocator
from flexbee_opt.control.ocp import NmpcOcp, NmpcSettings
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.effectiveness import effectiveness_matrix_paper, nozzle_wrench

REACTION_TORQUE_COEFFICIENT = 0.01  # [N m / N]


def _random_commands(params, rng):
    alpha = rng.uniform(0.0, params.alpha_max, 4)
    beta = rng.uniform(-math.pi, math.pi, 4)
    thrust = rng.uniform(params.thrust_min, params.thrust_max, 4)
    return alpha, beta, thrust


def test_plant_exact_allocator_and_nmpc_prediction_give_one_wrench(params):
    spinning = params.with_(reaction_torque_coefficient=REACTION_TORQUE_COEFFICIENT)
    plant_model = FlexbeeModel(spinning)  # inputs="commands", exact arm: what the plant integrates
    allocator = ExactAllocator(spinning)
    prediction = NmpcOcp(spinning, NmpcSettings(horizon=1)).model  # the NMPC's prediction model (forces in)
    x = plant_model.hover_state()
    rng = np.random.default_rng(11)
    for _ in range(20):
        alpha, beta, thrust = _random_commands(spinning, rng)
        forces = forces_from_commands(alpha, beta, thrust).reshape(-1)
        plant = np.asarray(plant_model.wrench(x, np.concatenate([alpha, beta, thrust]))).ravel()
        achieved = allocator.achieved_wrench(forces)
        predicted = np.asarray(prediction.wrench(x, forces)).ravel()
        np.testing.assert_allclose(achieved, plant, rtol=0, atol=1e-9)
        np.testing.assert_allclose(predicted, plant, rtol=0, atol=1e-9)
        # the fans' yaw torque is in all three: k_q sum_i sigma_i T_i on top of the nozzles' own moment
        without = np.asarray(nozzle_wrench(spinning, arm="exact", reaction_torque=False, forces=forces)).ravel()
        yaw = REACTION_TORQUE_COEFFICIENT * float(np.dot(spinning.spin_directions, thrust))
        assert plant[5] - without[5] == pytest.approx(yaw, abs=1e-12)
        np.testing.assert_allclose(plant[:5], without[:5], atol=1e-12)


def test_paper_arm_plant_and_prediction_agree_with_the_fan_torque(params):
    spinning = params.with_(reaction_torque_coefficient=REACTION_TORQUE_COEFFICIENT)
    plant_model = FlexbeeModel(spinning, arm="paper")
    prediction = NmpcOcp(spinning, NmpcSettings(horizon=1, arm="paper")).model
    x = plant_model.hover_state()
    rng = np.random.default_rng(12)
    for _ in range(10):
        alpha, beta, thrust = _random_commands(spinning, rng)
        forces = forces_from_commands(alpha, beta, thrust).reshape(-1)
        plant = np.asarray(plant_model.wrench(x, np.concatenate([alpha, beta, thrust]))).ravel()
        predicted = np.asarray(prediction.wrench(x, forces)).ravel()
        np.testing.assert_allclose(predicted, plant, rtol=0, atol=1e-9)
        # the paper's arm: A f plus the fan torque
        yaw = REACTION_TORQUE_COEFFICIENT * float(np.dot(spinning.spin_directions, thrust))
        np.testing.assert_allclose(plant, effectiveness_matrix_paper(spinning) @ forces + [0, 0, 0, 0, 0, yaw],
                                   atol=1e-12)


def test_wrench_needs_explicit_choices(params):
    forces = np.tile([0.0, 0.0, 5.0], 4)
    with pytest.raises(ValueError, match="arm"):
        nozzle_wrench(params, arm="fixed", reaction_torque=True, forces=forces)
    with pytest.raises(ValueError, match="reaction_torque"):
        nozzle_wrench(params, arm="exact", reaction_torque=None, forces=forces)
    with pytest.raises(ValueError, match="either forces"):
        nozzle_wrench(params, arm="exact", reaction_torque=True, forces=forces, tilts=np.zeros(8), thrusts=np.ones(4))
    with pytest.raises(TypeError):
        nozzle_wrench(params, forces=forces)  # no silent default for the arm or the fan torque
