"""RV-3SB kinematics: forward kinematics from the DH table and a warm-started inverse.

Notation (mm, rad; robot base frame). Standard Denavit-Hartenberg: link i is
``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with ``theta_i = q_i + offset_i`` where q is the joint value
as the controller reports it. The flange pose is ``T = A_1 ... A_6``. RV-3SB (docs/design.md, "MXT"):
d = 350, 0, 0, 270, 0, 85; a = 95, 245, 135, 0, 0, 0; alpha = -90, 0, -90, 90, -90, 0 deg; offsets J2 -90 deg
and J3 -90 deg (the controller's J3 = 90 deg puts the forearm horizontal, which centres the J3 range
-20..171 deg), so
q = (0, 0, 90, 0, 90, 0) deg is the upright arm with the flange pointing down at (365, 0, 645) mm.

Orientation is MELFA's A, B, C: fixed-axis X-Y-Z angles, ``R = Rz(C) Ry(B) Rx(A)``.

Inverse kinematics is damped least squares (Levenberg-Marquardt, Wampler 1986) on the 6-D pose error
``e = [p* - p; log(R* R^T)]`` with the geometric Jacobian J:
``dq = J^T (J J^T + lambda^2 I)^-1 W e``, iterated from the previous joint values (warm start), which keeps
the solution on the current arm configuration as a controller does; it stops at 1 um and 1 urad (a few
float32 steps of the packet), which one iteration reaches at normal speeds. No I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Arm:
    """A 6-axis arm: DH table (mm, rad), joint offsets, joint ranges (rad) and max joint speeds (rad/s)."""

    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]
    offset: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    qd_max: tuple[float, ...]
    name: str = "arm"
    _cos_alpha: np.ndarray = field(init=False, repr=False, compare=False)
    _sin_alpha: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("d", "a", "alpha", "offset", "q_min", "q_max", "qd_max"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"Arm.{name}: needs 6 values, got {len(getattr(self, name))}")
        object.__setattr__(self, "_cos_alpha", np.cos(np.asarray(self.alpha)))
        object.__setattr__(self, "_sin_alpha", np.sin(np.asarray(self.alpha)))


RV3SB = Arm(
    name="RV-3SB",
    d=(350.0, 0.0, 0.0, 270.0, 0.0, 85.0),
    a=(95.0, 245.0, 135.0, 0.0, 0.0, 0.0),
    alpha=(-90 * DEG, 0.0, -90 * DEG, 90 * DEG, -90 * DEG, 0.0),
    offset=(0.0, -90 * DEG, -90 * DEG, 0.0, 0.0, 0.0),
    q_min=(-170 * DEG, -90 * DEG, -20 * DEG, -160 * DEG, -120 * DEG, -360 * DEG),
    q_max=(170 * DEG, 135 * DEG, 171 * DEG, 160 * DEG, 120 * DEG, 360 * DEG),
    qd_max=(250 * DEG, 187 * DEG, 250 * DEG, 412 * DEG, 412 * DEG, 660 * DEG),
)
"""Mitsubishi RV-3SB (DH parameters as in docs/design.md and docs/melfa.md)."""

HOME_JOINTS = np.array([0.0, 0.0, 90 * DEG, 0.0, 90 * DEG, 0.0])
"""Upright arm, flange down: (365, 0, 645) mm, A = 180 deg, B = 0, C = 0."""


def frames(arm: Arm, q: np.ndarray) -> np.ndarray:
    """The 7 frames T_0 = I, T_1 = A_1, ..., T_6 = A_1..A_6 as a (7, 4, 4) array."""
    out = np.empty((7, 4, 4))
    out[0] = np.eye(4)
    for i in range(6):
        th = q[i] + arm.offset[i]
        ct, st = math.cos(th), math.sin(th)
        ca, sa = arm._cos_alpha[i], arm._sin_alpha[i]
        link = np.array(
            [
                [ct, -st * ca, st * sa, arm.a[i] * ct],
                [st, ct * ca, -ct * sa, arm.a[i] * st],
                [0.0, sa, ca, arm.d[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        out[i + 1] = out[i] @ link
    return out


def rotation_abc(a: float, b: float, c: float) -> np.ndarray:
    """R = Rz(c) Ry(b) Rx(a), MELFA's A, B, C."""
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    return np.array(
        [
            [cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa],
            [sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa],
            [-sb, cb * sa, cb * ca],
        ]
    )


def abc_of(rot: np.ndarray) -> tuple[float, float, float]:
    """A, B, C of a rotation matrix (inverse of :func:`rotation_abc`; B in [-pi/2, pi/2])."""
    b = math.atan2(-rot[2, 0], math.hypot(rot[0, 0], rot[1, 0]))
    a = math.atan2(rot[2, 1], rot[2, 2])
    c = math.atan2(rot[1, 0], rot[0, 0])
    return a, b, c


def forward(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Flange pose (x, y, z mm, a, b, c rad) of joint values q (rad)."""
    t = frames(arm, q)[6]
    a, b, c = abc_of(t[:3, :3])
    return np.array([t[0, 3], t[1, 3], t[2, 3], a, b, c])


def wrist_reach(arm: Arm, pose: np.ndarray) -> tuple[float, float, float]:
    """Shoulder-to-wrist-centre distance of a flange pose, and the least and greatest the arm reaches (mm).

    For arms shaped like the RV-3SB (d2 = d3 = 0, spherical wrist): the wrist centre is
    ``p_w = p - d6 z_tool``, the shoulder (J2 axis) sits at radius a1 and height d1 in the J1 plane, and the
    elbow triangle has sides a2 and hypot(a3, d4). A pose is reachable only if
    ``|a2 - hypot(a3, d4)| <= |p_w - shoulder| <= a2 + hypot(a3, d4)``.
    """
    rot = rotation_abc(pose[3], pose[4], pose[5])
    wx, wy, wz = (pose[i] - arm.d[5] * rot[i, 2] for i in range(3))
    distance = math.hypot(math.hypot(wx, wy) - arm.a[0], wz - arm.d[0])
    upper, fore = arm.a[1], math.hypot(arm.a[2], arm.d[3])
    return distance, abs(upper - fore), upper + fore


def _rotation_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vector w with exp([w]x) = rot (axis times angle)."""
    cos_angle = max(-1.0, min(1.0, (rot[0, 0] + rot[1, 1] + rot[2, 2] - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    vee = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-9:
        return vee / 2.0
    if angle > math.pi - 1e-6:
        # near pi the skew part vanishes: take the axis from the symmetric part.
        k = int(np.argmax(np.diag(rot)))
        axis = (rot[:, k] + np.eye(3)[k]) / math.sqrt(max(2.0 * (1.0 + rot[k, k]), 1e-12))
        return axis * angle
    return vee * (angle / (2.0 * math.sin(angle)))


@dataclass
class IKResult:
    """Outcome of :func:`inverse`: joints, convergence, residual position (mm) and orientation (rad) error."""

    q: np.ndarray
    converged: bool
    position_error: float
    orientation_error: float
    iterations: int


def inverse(
    arm: Arm,
    pose: np.ndarray,
    q_start: np.ndarray,
    *,
    max_iterations: int = 30,
    position_tol: float = 1e-3,
    orientation_tol: float = 1e-6,
    damping: float = 1.0,
    orientation_weight: float = 300.0,
) -> IKResult:
    """Joint values for a flange pose (mm, rad) by damped least squares from ``q_start`` (warm start).

    ``orientation_weight`` (mm per rad) scales the rotation error so that both parts of e are comparable;
    ``damping`` is lambda in mm. Joint ranges are not enforced here (the controller checks them).
    """
    target_p = np.asarray(pose[:3], dtype=float)
    target_r = rotation_abc(pose[3], pose[4], pose[5])
    q = np.array(q_start, dtype=float)
    weight = np.array([1.0, 1.0, 1.0, orientation_weight, orientation_weight, orientation_weight])
    jac = np.empty((6, 6))
    lam2 = damping * damping * np.eye(6)
    pos_err = rot_err = math.inf
    for iteration in range(max_iterations + 1):
        t = frames(arm, q)
        p_end = t[6, :3, 3]
        dp = target_p - p_end
        dw = _rotation_log(target_r @ t[6, :3, :3].T)
        pos_err, rot_err = float(np.linalg.norm(dp)), float(np.linalg.norm(dw))
        if pos_err <= position_tol and rot_err <= orientation_tol:
            return IKResult(q, True, pos_err, rot_err, iteration)
        if iteration == max_iterations:
            break
        ex, ey, ez = p_end
        for i in range(6):
            zx, zy, zz = t[i, :3, 2]
            rx, ry, rz = ex - t[i, 0, 3], ey - t[i, 1, 3], ez - t[i, 2, 3]
            jac[0, i] = zy * rz - zz * ry  # z_i x (p_end - p_i), written out: np.cross costs 17 us
            jac[1, i] = zz * rx - zx * rz
            jac[2, i] = zx * ry - zy * rx
            jac[3, i], jac[4, i], jac[5, i] = zx, zy, zz
        jw = jac * weight[:, None]
        e = np.concatenate((dp, dw)) * weight
        q += jw.T @ np.linalg.solve(jw @ jw.T + lam2, e)
    return IKResult(q, False, pos_err, rot_err, max_iterations)
