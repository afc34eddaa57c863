"""Scripted waypoint plans for the two sim tasks (the paper's scripted demonstrations,
Section 5 and Appendix; the timings follow the public scripted policies of tonyzhaozh/act,
``scripted_policy.py``).

A plan reads the object pose at t = 0 and lays out timed end-effector waypoints (xyz,
orientation, gripper) for each arm; between waypoints the position and gripper are
interpolated linearly in time and the orientation by spherical linear interpolation (the
public implementation blends quaternion components linearly, which leaves the unit sphere).
Pure numpy: the mocap rollout that executes a plan is ``alohakit.scripted``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# --------------------------------------------------------------------------- quaternions
# wxyz, unit norm.


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_from_axis_angle(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    half = np.radians(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis / np.linalg.norm(axis)])


def slerp(q0: np.ndarray, q1: np.ndarray, frac: float) -> np.ndarray:
    """Spherical linear interpolation from q0 (frac 0) to q1 (frac 1), shortest arc."""
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # q and -q are the same rotation; take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to rounding and avoids 0/0
        q = q0 + frac * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - frac) * theta) * q0 + np.sin(frac * theta) * q1) / np.sin(theta)


# ----------------------------------------------------------------------------- waypoints


@dataclass(frozen=True)
class Waypoint:
    """End-effector target of one arm at step ``t``: mocap xyz (3), quat wxyz (4), gripper
    normalized (0 closed, 1 open)."""

    t: int
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    gripper: float


def interpolate(waypoints: list[Waypoint], t: float) -> np.ndarray:
    """(8,) xyz, quat, gripper at time ``t``; held constant outside the waypoints' span."""
    if t <= waypoints[0].t:
        w = waypoints[0]
        return np.array([*w.xyz, *w.quat, w.gripper], dtype=np.float64)
    for a, b in zip(waypoints, waypoints[1:]):
        if a.t <= t < b.t:
            frac = (t - a.t) / (b.t - a.t)
            xyz = np.add(a.xyz, frac * np.subtract(b.xyz, a.xyz))
            quat = slerp(np.asarray(a.quat, dtype=np.float64), np.asarray(b.quat, dtype=np.float64),
                         frac)
            gripper = a.gripper + frac * (b.gripper - a.gripper)
            return np.array([*xyz, *quat, gripper])
    w = waypoints[-1]
    return np.array([*w.xyz, *w.quat, w.gripper], dtype=np.float64)


def _wp(t: int, xyz, quat, gripper: float) -> Waypoint:
    return Waypoint(t, tuple(float(v) for v in xyz), tuple(float(v) for v in quat), float(gripper))


# Orientations in the mocap frame, where identity holds the gripper level and pointing at
# the other arm (as in tonyzhaozh/act ``scripted_policy.py``).
_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
_RIGHT_PICK = quat_mul(_LEVEL, quat_from_axis_angle([0, 1, 0], -60))  # tilted 60 deg down
_LEFT_PICK = quat_mul(_LEVEL, quat_from_axis_angle([0, 1, 0], 60))
_LEFT_MEET = quat_from_axis_angle([1, 0, 0], 90)  # fingers vertical, to take the cube


def transfer_cube_waypoints(object_pose: np.ndarray, start: np.ndarray) -> tuple[list, list]:
    """Left and right waypoints: the right arm picks the cube and meets the left arm at
    (0, 0.5, 0.25), where the left arm closes on the cube and the right opens.

    Args:
        object_pose: (7,) cube xyz + quat at t = 0.
        start: (2, 7) mocap poses at t = 0, left first.
    """
    cube = object_pose[:3]
    meet = np.array([0.0, 0.5, 0.25])
    left = [
        _wp(0, start[0, :3], start[0, 3:], 0),
        _wp(100, meet + [-0.1, 0, -0.02], _LEFT_MEET, 1),  # approach the meeting point
        _wp(260, meet + [0.02, 0, -0.02], _LEFT_MEET, 1),  # around the cube
        _wp(310, meet + [0.02, 0, -0.02], _LEFT_MEET, 0),  # close
        _wp(360, meet + [-0.1, 0, -0.02], _LEVEL, 0),  # pull away with it
        _wp(400, meet + [-0.1, 0, -0.02], _LEVEL, 0),
    ]
    right = [
        _wp(0, start[1, :3], start[1, 3:], 0),
        _wp(90, cube + [0, 0, 0.08], _RIGHT_PICK, 1),  # above the cube
        _wp(130, cube + [0, 0, -0.015], _RIGHT_PICK, 1),  # down around it
        _wp(170, cube + [0, 0, -0.015], _RIGHT_PICK, 0),  # close
        # Lift to the meeting point over 70 steps, not the public script's 50 (t = 170..220):
        # at that pace the joint-space replay's position servos (frictionloss up to 60 N m
        # against kp 800-1600) trail the mocap arm, the cube shifts in the fingertip grasp
        # and the left finger often pushes it off at the hand-over, so it falls though the
        # touch already scored stage 4 (the README has the counts).
        _wp(210, meet + [0.05, 0, 0], _RIGHT_PICK, 0),
        _wp(240, meet, _RIGHT_PICK, 0),
        _wp(310, meet, _RIGHT_PICK, 1),  # open: the left gripper holds it now
        _wp(360, meet + [0.1, 0, 0], _RIGHT_PICK, 1),  # away
        _wp(400, meet + [0.1, 0, 0], _RIGHT_PICK, 1),
    ]
    return left, right


def insertion_waypoints(object_pose: np.ndarray, start: np.ndarray) -> tuple[list, list]:
    """Left and right waypoints: the left arm picks the socket, the right the peg; they
    meet around (0, 0.5, 0.15) and the peg is pushed into the socket.

    Args:
        object_pose: (14,) peg xyz + quat, socket xyz + quat at t = 0.
        start: (2, 7) mocap poses at t = 0, left first.
    """
    peg, socket = object_pose[:3], object_pose[7:10]
    meet = np.array([0.0, 0.5, 0.15])
    lift_right = 0.00715  # the peg sits this much higher in the right gripper
    left = [
        _wp(0, start[0, :3], start[0, 3:], 0),
        _wp(120, socket + [0, 0, 0.08], _LEFT_PICK, 1),  # above the socket
        _wp(170, socket + [0, 0, -0.03], _LEFT_PICK, 1),  # down around it
        _wp(220, socket + [0, 0, -0.03], _LEFT_PICK, 0),  # close
        _wp(285, meet + [-0.1, 0, 0], _LEFT_PICK, 0),  # to the meeting point
        _wp(340, meet + [-0.05, 0, 0], _LEFT_PICK, 0),  # insert
        _wp(400, meet + [-0.05, 0, 0], _LEFT_PICK, 0),
    ]
    right = [
        _wp(0, start[1, :3], start[1, 3:], 0),
        _wp(120, peg + [0, 0, 0.08], _RIGHT_PICK, 1),
        _wp(170, peg + [0, 0, -0.03], _RIGHT_PICK, 1),
        _wp(220, peg + [0, 0, -0.03], _RIGHT_PICK, 0),
        _wp(285, meet + [0.1, 0, lift_right], _RIGHT_PICK, 0),
        _wp(340, meet + [0.05, 0, lift_right], _RIGHT_PICK, 0),
        _wp(400, meet + [0.05, 0, lift_right], _RIGHT_PICK, 0),
    ]
    return left, right


#: plan(object_pose (S,), start mocap poses (2, 7)) -> (left waypoints, right waypoints).
WaypointPlan = Callable[[np.ndarray, np.ndarray], tuple[list[Waypoint], list[Waypoint]]]
