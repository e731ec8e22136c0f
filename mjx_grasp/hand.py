"""ReFlex TakkTile constants: names, limits, coupling ratios and grasp geometry (OI §1)."""

from __future__ import annotations

import numpy as np

#: Wrist servo joints, in chain order (x, y, z slides; yaw, pitch, roll hinges), OI §1.7.
WRIST_JOINTS = ("wrist_x", "wrist_y", "wrist_z", "wrist_yaw", "wrist_pitch", "wrist_roll")
#: Finger joints per finger: proximal, flexure hinge 1, flexure hinge 2 (OI §1.2-1.3).
FINGER_JOINTS = tuple((f"proximal_{i}", f"flex_{i}", f"distal_{i}") for i in (1, 2, 3))
PRESHAPE_JOINTS = ("preshape_1", "preshape_2")
#: Sensing pads in observation order (types.PADS).
PAD_GEOMS = ("palm_pad", "proximal_1_pad", "distal_1_pad", "proximal_2_pad", "distal_2_pad",
             "proximal_3_pad", "distal_3_pad")
#: Bodies whose frame defines each pad's inner face normal (+z of the body frame).
PAD_FRAME_BODIES = ("shell", "proximal_1", "distal_1", "proximal_2", "distal_2", "proximal_3", "distal_3")
#: Index of the finger (0..2) each pad belongs to; -1 for the palm.
PAD_FINGER = np.array([-1, 0, 0, 1, 1, 2, 2])
OBJECT_GEOMS = ("object_box", "object_cylinder", "object_sphere")
MOUNT_GEOMS = tuple(f"mount_board_{k}" for k in range(4))

#: Motor command m drives proximal target m / 1.4 and each flexure hinge 0.2 m / 1.4 (OI §1.3).
MOTOR_TO_PROXIMAL = 1.0 / 1.4
MOTOR_TO_FLEX = 0.2 / 1.4
MOTOR_MAX = 3.55
#: Tool centre point in the shell frame (OI §1.1).
TCP_IN_SHELL = np.array([0.02, 0.0, 0.09228])
#: The planned grasp puts the TCP this far in front of the object centre along world -y (OI §3.1).
GRASP_OFFSET = 0.05
#: Nominal shell orientation of the side grasp: roll -pi/2 (shell z -> world +y, shell y -> world -z).
GRASP_RPY = np.array([-np.pi / 2, 0.0, 0.0])
#: Object spawn position in the world (x, y); z depends on the object (OI §1.9).
OBJECT_XY = np.array([0.0, 0.2])
#: Top surface of the sphere mount at the pit centre above the ground, and the board slope (OI §1.9).
MOUNT_CENTER_HEIGHT = 0.0214
MOUNT_SLOPE_RAD = np.deg2rad(5.0)
#: Palm half-height along shell y used by the vertical-clearance check (OI §3.3).
PALM_HALF_HEIGHT = 0.042
