"""Pinocchio, PlaCo and MuJoCo agree with the iKin DH chain on the generated models."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import placo
import pytest

from qpdual.resources import icub_mjcf, icub_urdf
from qpdual.robot import icub

N_CONFIGS = 500
TOL = 1e-9


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation, accurate near zero (arccos of the trace is not: ~1e-8 floor)."""
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos = 0.5 * (np.trace(R) - 1.0)
    return float(np.arctan2(sin, cos))


def pose_error(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    return (
        float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3])),
        rotation_angle(T_ref[:3, :3].T @ T[:3, :3]),
    )


@pytest.fixture(scope="module")
def table() -> icub.DHTable:
    return icub.load_dh_table()


@pytest.fixture(scope="module")
def configurations() -> np.ndarray:
    lower, upper = icub.joint_limits()
    rng = np.random.default_rng(20180501)
    return rng.uniform(lower, upper, size=(N_CONFIGS, len(lower)))


def dh_hand_poses(table: icub.DHTable, q: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "left": icub.dh_forward_kinematics(table, "left", q[:3], q[3:10]),
        "right": icub.dh_forward_kinematics(table, "right", q[:3], q[10:17]),
    }


def test_pinocchio_hand_poses_equal_the_dh_chain(table, configurations):
    model = pin.buildModelFromUrdf(str(icub_urdf()))
    data = model.createData()
    names = [model.names[i] for i in range(1, model.njoints)]
    perm = np.array([icub.JOINT_NAMES.index(n) for n in names])  # pinocchio index -> canonical
    frames = {s: model.getFrameId(f) for s, f in icub.HAND_FRAMES.items()}
    root = model.getFrameId(icub.ROOT_FRAME)
    worst = [0.0, 0.0]
    for q in configurations:
        pin.framesForwardKinematics(model, data, q[perm])
        T_root = data.oMf[root].homogeneous
        for side, T_ref in dh_hand_poses(table, q).items():
            T = np.linalg.inv(T_root) @ data.oMf[frames[side]].homogeneous
            e = pose_error(T, T_ref)
            worst = [max(worst[0], e[0]), max(worst[1], e[1])]
    assert worst[0] < TOL and worst[1] < TOL, worst


def test_placo_hand_poses_equal_the_dh_chain(table, configurations):
    robot = placo.RobotWrapper(str(icub_urdf()), placo.Flags.ignore_collisions)
    names = list(robot.joint_names())
    assert sorted(names) == sorted(icub.JOINT_NAMES)
    worst = [0.0, 0.0]
    for q in configurations:
        for name, value in zip(icub.JOINT_NAMES, q):
            robot.set_joint(name, float(value))
        robot.update_kinematics()
        T_root = robot.get_T_world_frame(icub.ROOT_FRAME)
        for side, T_ref in dh_hand_poses(table, q).items():
            T = np.linalg.inv(T_root) @ robot.get_T_world_frame(icub.HAND_FRAMES[side])
            e = pose_error(T, T_ref)
            worst = [max(worst[0], e[0]), max(worst[1], e[1])]
    assert worst[0] < TOL and worst[1] < TOL, worst


def test_mujoco_hand_poses_equal_the_dh_chain(table, configurations):
    model = mujoco.MjModel.from_xml_path(str(icub_mjcf()))
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in icub.JOINT_NAMES]
    sites = {s: model.site(f).id for s, f in icub.HAND_FRAMES.items()}
    root = model.site(icub.ROOT_FRAME).id
    worst = [0.0, 0.0]

    def site_pose(sid: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = data.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = data.site_xpos[sid]
        return T

    for q in configurations:
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        T_root = site_pose(root)
        for side, T_ref in dh_hand_poses(table, q).items():
            T = np.linalg.inv(T_root) @ site_pose(sites[side])
            e = pose_error(T, T_ref)
            worst = [max(worst[0], e[0]), max(worst[1], e[1])]
    assert worst[0] < TOL and worst[1] < TOL, worst


def test_dh_chain_matches_an_independent_hand_computation(table):
    """Guard the reference itself: at q = 0 the right hand follows H0 and the raw rows."""
    T = table.H0.copy()
    rows = [
        (0.032, 0.0, 90, 0), (0.0, -0.0055, 90, -90), (-0.0233647, -0.1433, 90, -105),
        (0.0, -0.10774, 90, -90), (0.0, 0.0, -90, -90), (-0.015, -0.15228, -90, -105),
        (0.015, 0.0, 90, 0), (0.0, -0.1413, 90, -90), (0.0, 0.0, 90, 90), (0.0625, 0.02598, 0, 180),
    ]
    for a, d, alpha, off in rows:
        th, al = np.deg2rad(off), np.deg2rad(alpha)
        T = T @ np.array([
            [np.cos(th), -np.sin(th) * np.cos(al), np.sin(th) * np.sin(al), a * np.cos(th)],
            [np.sin(th), np.cos(th) * np.cos(al), -np.cos(th) * np.sin(al), a * np.sin(th)],
            [0, np.sin(al), np.cos(al), d],
            [0, 0, 0, 1],
        ])
    ref = icub.dh_forward_kinematics(table, "right", np.zeros(3), np.zeros(7))
    assert np.abs(T - ref).max() < 1e-15
