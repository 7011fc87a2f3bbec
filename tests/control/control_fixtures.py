import numpy as np
import pytest

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, Grasp
from qpdual.robot import icub

#: A 0.24 m parcel 0.28 m in front of the waist, 8 cm above it (root_link).
PARCEL_CENTER = np.array([-0.28, 0.0, 0.08])
PARCEL_WIDTH = 0.24


def converge_to_grasp(grasp: Grasp, lock_torso: bool, ticks: int = 3000) -> np.ndarray:
    """Reach the grasp from the nominal pose with the controller itself (closed chain off)."""
    controller = DualArmController(
        grasp=grasp, config=ControllerConfig(dt=1e-3, closed_chain="off", hand_gain=20.0,
                                             lock_torso=lock_torso))
    q, dq = icub.nominal_configuration(), np.zeros(17)
    for k in range(ticks):
        command, status = controller.step(q, dq, {}, k * 1e-3)
        q, dq = command.position, command.velocity
    assert status.left_position_error < 1e-4 and status.right_position_error < 1e-4
    return q


@pytest.fixture(scope="session")
def grasp() -> Grasp:
    return Grasp.palms_facing(PARCEL_CENTER, PARCEL_WIDTH)


@pytest.fixture(scope="session")
def grasp_configuration(grasp) -> np.ndarray:
    return converge_to_grasp(grasp, lock_torso=False)


@pytest.fixture(scope="session")
def grasp_configuration_torso_locked(grasp) -> np.ndarray:
    return converge_to_grasp(grasp, lock_torso=True)
