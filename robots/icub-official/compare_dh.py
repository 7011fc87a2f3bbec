#!/usr/bin/env python3
"""How far the official iCub model's hand frames are from the iKin DH table's.

For each hand: over ``N`` random configurations (uniform within the joint limits of the
``icub-official`` description, seed given) the largest and median difference between
``l_hand_dh_frame`` / ``r_hand_dh_frame`` (Pinocchio on ``icub_official.urdf``) and
:func:`qpdual.robot.icub.dh_forward_kinematics` on ``arm_dh_v2.yaml`` (position in mm,
rotation angle of :math:`R_{urdf}^\\top R_{dh}` in degrees); and both hands' positions at
the nominal pose::

    python robots/icub-official/compare_dh.py [--samples 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
if str(REPO / "src") not in sys.path:
    sys.path.insert(0, str(REPO / "src"))

from qpdual.robot.description import load_robot  # noqa: E402
from qpdual.robot.icub import dh_forward_kinematics, load_dh_table  # noqa: E402


def hand_errors(samples: int, seed: int) -> dict:
    import pinocchio as pin

    robot = load_robot("icub-official")
    model = robot.build_model()
    data = model.createData()
    table = load_dh_table()
    rng = np.random.default_rng(seed)
    torso = [robot.joint_index(j) for j in ("torso_pitch", "torso_roll", "torso_yaw")]
    out = {}
    configurations = rng.uniform(robot.lower, robot.upper, size=(samples, robot.n_joints))
    for side, prefix in (("left", "l_"), ("right", "r_")):
        arm = [k for k, j in enumerate(robot.joint_names) if j.startswith(prefix)]
        frame = model.getFrameId(robot.hand_frame(side))
        position, rotation = [], []
        for q in configurations:
            pin.framesForwardKinematics(model, data, q)
            M = data.oMf[frame]
            T = dh_forward_kinematics(table, side, q[torso], q[arm])
            position.append(1000 * np.linalg.norm(M.translation - T[:3, 3]))
            rotation.append(np.degrees(np.linalg.norm(pin.log3(M.rotation.T @ T[:3, :3]))))
        pin.framesForwardKinematics(model, data, robot.nominal)
        T = dh_forward_kinematics(table, side, robot.nominal[torso], robot.nominal[arm])
        out[side] = dict(position=np.array(position), rotation=np.array(rotation),
                         nominal_urdf=data.oMf[frame].translation.copy(), nominal_dh=T[:3, 3])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    errors = hand_errors(args.samples, args.seed)
    print(f"{args.samples} configurations within the limits, seed {args.seed}")
    print(f"{'hand':<6} {'pos max mm':>11} {'pos median mm':>14} {'rot max deg':>12} "
          f"{'rot median deg':>15}")
    for side, e in errors.items():
        print(f"{side:<6} {e['position'].max():>11.3f} {np.median(e['position']):>14.3f} "
              f"{e['rotation'].max():>12.3f} {np.median(e['rotation']):>15.3f}")
    print("nominal pose, hand position (m, root_link):")
    for side, e in errors.items():
        print(f"  {side:<6} official {np.round(e['nominal_urdf'], 4)}  DH {np.round(e['nominal_dh'], 4)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
