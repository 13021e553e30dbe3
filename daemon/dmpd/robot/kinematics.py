"""RV-3SB kinematics: forward kinematics from the DH table and a warm-started inverse.

Notation (mm, rad; robot base frame). Standard Denavit-Hartenberg: link i is
``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with ``theta_i = q_i + offset_i`` where q is the joint value
as the controller reports it. The flange pose is ``T = A_1 ... A_6``. RV-3SB (docs/design.md, "MXT"):
d = 350, 0, 0, 270, 0, 85; a = 95, 245, 135, 0, 0, 0; alpha = -90, 0, -90, 90, -90, 0 deg; offsets J2 -90 deg
and J3 -90 deg (the controller's J3 = 90 deg puts the forearm horizontal, which centres the J3 range
-20..171 deg), so
q = (0, 0, 90, 0, 90, 0) deg is the upright arm with the flange pointing down at (365, 0, 645) mm.

Orientation is MELFA's A, B, C: fixed-axis X-Y-Z angles, ``R = Rz(C) Ry(B) Rx(A)``.

Inverse kinematics, closed form (:func:`closed_form_solutions`, for arms shaped like the RV-3SB: d2 = d3 =
d5 = 0, a4 = a5 = a6 = 0, the alphas above; a spherical wrist). The wrist centre ``p_w = p - d6 z_6`` gives
J1 = atan2(w_y, w_x) (or that + pi, the arm reaching back over its base); in the J1 plane, with
``u = w_x c1 + w_y s1 - a1`` and ``v = d1 - w_z`` (frame 1's y axis points down),

    u = a2 c2 + L cos(th2 + th3 + phi),   v = a2 s2 + L sin(th2 + th3 + phi),   L = hypot(a3, d4),
    phi = atan2(d4, a3)

a two-link arm: ``cos(th3 + phi) = (u^2 + v^2 - a2^2 - L^2) / (2 a2 L)`` (elbow up or down), then th2.
The wrist: ``R_3^T R = Rz(th4) Ry(-th5) Rz(th6)`` (Z-Y-Z angles; two solutions, th5 of either sign), with
th4 + th6 alone determined at th5 = 0, the wrist singularity. Of the up to 8 solutions :func:`inverse`
takes the one nearest the previous joint values (each joint within pi of its previous value), as a
controller keeps its arm configuration, if every joint moved by at most ``CLOSED_FORM_STEP`` and |J5| is at
least ``CLOSED_FORM_J5``, and if the forward kinematics of it meets the pose within the tolerances.

Otherwise (a flip of configuration, the wrist near its singularity, a pose out of reach, another arm) it is
damped least squares (Levenberg-Marquardt, Wampler 1986) on the 6-D pose error
``e = [p* - p; log(R* R^T)]`` with the geometric Jacobian J:
``dq = J^T (J J^T + lambda^2 I)^-1 W e``, iterated from the previous joint values (warm start), which keeps
the solution on the current arm configuration as a controller does; it stops at 1 um and 1 urad (a few
float32 steps of the packet), which one iteration reaches at normal speeds. Near J5 = 0 it fails to hold the
orientation about the forearm, which the simulator reports as the wrist singularity's alarm. The closed
form costs about a sixth of an iteration (the simulator solves twice a cycle). No I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DEG = math.pi / 180.0
_RV_ALPHA = (-90 * DEG, 0.0, -90 * DEG, 90 * DEG, -90 * DEG, 0.0)
CLOSED_FORM_STEP = 0.3
"""rad: the closed form's nearest solution is taken only if no joint moved by more than this from the previous
values (a step a warm-started iteration follows on the same configuration); beyond, the iteration decides."""
CLOSED_FORM_J5 = 2.0 * DEG
"""|J5| below which the iteration decides (near the wrist singularity, where it fails as a controller
does)."""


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
    closed_form: bool = field(init=False, repr=False, compare=False)
    """The arm has the RV-3SB's shape (see the module docstring), so :func:`closed_form_solutions` applies."""

    def __post_init__(self) -> None:
        for name in ("d", "a", "alpha", "offset", "q_min", "q_max", "qd_max"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"Arm.{name}: needs 6 values, got {len(getattr(self, name))}")
        object.__setattr__(self, "_cos_alpha", np.cos(np.asarray(self.alpha)))
        object.__setattr__(self, "_sin_alpha", np.sin(np.asarray(self.alpha)))
        shaped = (
            self.d[1] == self.d[2] == self.d[4] == 0.0
            and self.a[3] == self.a[4] == self.a[5] == 0.0
            and all(abs(x - y) < 1e-12 for x, y in zip(self.alpha, _RV_ALPHA, strict=True))
            and self.a[1] > 0.0
            and math.hypot(self.a[2], self.d[3]) > 0.0
        )
        object.__setattr__(self, "closed_form", shaped)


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


Rows = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
"""A 3x3 rotation as its rows (what :func:`flange` gives)."""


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


def abc_of(rot: np.ndarray | Rows) -> tuple[float, float, float]:
    """A, B, C of a rotation matrix, an array or its rows (inverse of :func:`rotation_abc`; B in
    [-pi/2, pi/2])."""
    b = math.atan2(-rot[2][0], math.hypot(rot[0][0], rot[1][0]))
    a = math.atan2(rot[2][1], rot[2][2])
    c = math.atan2(rot[1][0], rot[0][0])
    return a, b, c


def flange(arm: Arm, q: np.ndarray) -> tuple[tuple[float, float, float], Rows]:
    """Position (mm) and rotation (rows) of the flange for joint values q: the chain of :func:`frames` in
    scalar arithmetic, no arrays (the simulator needs it every cycle)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    for i in range(6):
        th = float(q[i]) + arm.offset[i]
        ct, st = math.cos(th), math.sin(th)
        ca, sa = float(arm._cos_alpha[i]), float(arm._sin_alpha[i])
        a, d = arm.a[i], arm.d[i]
        # T <- T A_i,  A_i = [[ct, -st ca, st sa, a ct], [st, ct ca, -ct sa, a st], [0, sa, ca, d]]
        act, ast = a * ct, a * st
        px, py, pz = (
            px + r00 * act + r01 * ast + r02 * d,
            py + r10 * act + r11 * ast + r12 * d,
            pz + r20 * act + r21 * ast + r22 * d,
        )
        r00, r01, r02 = (
            r00 * ct + r01 * st,
            (r01 * ct - r00 * st) * ca + r02 * sa,
            (r00 * st - r01 * ct) * sa + r02 * ca,
        )
        r10, r11, r12 = (
            r10 * ct + r11 * st,
            (r11 * ct - r10 * st) * ca + r12 * sa,
            (r10 * st - r11 * ct) * sa + r12 * ca,
        )
        r20, r21, r22 = (
            r20 * ct + r21 * st,
            (r21 * ct - r20 * st) * ca + r22 * sa,
            (r20 * st - r21 * ct) * sa + r22 * ca,
        )
    return (px, py, pz), ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))


def forward(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Flange pose (x, y, z mm, a, b, c rad) of joint values q (rad)."""
    (x, y, z), rot = flange(arm, q)
    return np.array([x, y, z, *abc_of(rot)])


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


def closed_form_solutions(arm: Arm, pose: np.ndarray) -> list[list[float]]:
    """Every joint solution of a flange pose (mm, rad) for an arm of the RV-3SB's shape (``arm.closed_form``;
    module docstring): up to 8 (shoulder front or back, elbow up or down, wrist of either sign), as joint
    values (th - offset, not wrapped); none out of reach. At J5 = 0 each wrist gives one of the many (th4
    taken 0). Joint ranges are not checked here."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rotation_abc(pose[3], pose[4], pose[5]).tolist()
    d1, d4, d6 = arm.d[0], arm.d[3], arm.d[5]
    a1, a2, a3 = arm.a[0], arm.a[1], arm.a[2]
    off = arm.offset
    wx, wy, wz = float(pose[0]) - d6 * r02, float(pose[1]) - d6 * r12, float(pose[2]) - d6 * r22
    fore = math.hypot(a3, d4)
    phi = math.atan2(d4, a3)
    base = math.atan2(wy, wx)
    out: list[list[float]] = []
    for th1 in (base, base + math.pi):
        c1, s1 = math.cos(th1), math.sin(th1)
        u = wx * c1 + wy * s1 - a1
        v = d1 - wz
        cos_elbow = (u * u + v * v - a2 * a2 - fore * fore) / (2.0 * a2 * fore)
        if not -1.0 <= cos_elbow <= 1.0:
            continue
        for psi in (math.acos(cos_elbow), -math.acos(cos_elbow)):
            th3 = psi - phi
            th2 = math.atan2(v, u) - math.atan2(fore * math.sin(psi), a2 + fore * math.cos(psi))
            # R_3 = Rz(th1) Rx(-90) Rz(th2 + th3) Rx(-90) (alpha2 = 0: th2 and th3 act as one)
            #     = [[c1 c23, s1, -c1 s23], [s1 c23, -c1, -s1 s23], [-s23, 0, -c23]];  m = R_3^T R
            c23, s23 = math.cos(th2 + th3), math.sin(th2 + th3)
            x0, x1, x2 = c1 * c23, s1 * c23, -s23  # R_3's columns
            y0, y1 = s1, -c1
            z0, z1, z2 = -c1 * s23, -s1 * s23, -c23
            m00 = x0 * r00 + x1 * r10 + x2 * r20
            m02 = x0 * r02 + x1 * r12 + x2 * r22
            m10 = y0 * r00 + y1 * r10
            m12 = y0 * r02 + y1 * r12
            m20 = z0 * r00 + z1 * r10 + z2 * r20
            m21 = z0 * r01 + z1 * r11 + z2 * r21
            m22 = z0 * r02 + z1 * r12 + z2 * r22
            sin_beta = math.hypot(m02, m12)
            for sign in (1.0, -1.0):  # m = Rz(th4) Ry(beta) Rz(th6), beta = -th5
                beta = math.atan2(sign * sin_beta, m22)
                if sin_beta > 1e-12:
                    th4 = math.atan2(sign * m12, sign * m02)
                    th6 = math.atan2(sign * m21, -sign * m20)
                else:  # J5 = 0 (or 180 deg): only th4 + th6 (or th6 - th4) is fixed
                    th4 = 0.0
                    th6 = math.atan2(m10, m00) if m22 > 0.0 else -math.atan2(m10, -m00)
                out.append(
                    [th1 - off[0], th2 - off[1], th3 - off[2], th4 - off[3], -beta - off[4], th6 - off[5]]
                )
    return out


def _closed_form_near(
    arm: Arm, pose: np.ndarray, target_r: np.ndarray, q_start: np.ndarray
) -> IKResult | None:
    """:func:`inverse`'s closed form (module docstring): the solution nearest ``q_start``, or None."""
    sols = closed_form_solutions(arm, pose)
    if not sols:
        return None
    # each joint within pi of where it was (the controller's joints are not wrapped)
    near = np.array(sols)
    near -= q_start
    near += math.pi
    near %= 2.0 * math.pi
    near -= math.pi
    steps = np.abs(near).max(axis=1)
    k = int(steps.argmin())
    best = q_start + near[k]
    if steps[k] > CLOSED_FORM_STEP or abs(math.sin(best[4] + arm.offset[4])) < math.sin(CLOSED_FORM_J5):
        return None
    (x, y, z), rot = flange(arm, best)
    pos_err = math.sqrt((pose[0] - x) ** 2 + (pose[1] - y) ** 2 + (pose[2] - z) ** 2)
    # the angle of E = R* R^T: atan2 of |vee(E)| / 2 and (trace E - 1) / 2
    t = target_r.tolist()
    e = [
        [t[i][0] * rot[j][0] + t[i][1] * rot[j][1] + t[i][2] * rot[j][2] for j in range(3)] for i in range(3)
    ]
    vee = math.sqrt((e[2][1] - e[1][2]) ** 2 + (e[0][2] - e[2][0]) ** 2 + (e[1][0] - e[0][1]) ** 2)
    rot_err = math.atan2(vee / 2.0, (e[0][0] + e[1][1] + e[2][2] - 1.0) / 2.0)
    return IKResult(best, True, pos_err, rot_err, 0)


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
    """Joint values for a flange pose (mm, rad) nearest ``q_start`` (warm start): the closed form where it
    applies, else damped least squares from ``q_start`` (module docstring). ``iterations`` is 0 for the
    closed form.

    ``orientation_weight`` (mm per rad) scales the rotation error so that both parts of e are comparable;
    ``damping`` is lambda in mm. Joint ranges are not enforced here (the controller checks them).
    """
    target_p = np.asarray(pose[:3], dtype=float)
    target_r = rotation_abc(pose[3], pose[4], pose[5])
    q = np.array(q_start, dtype=float)
    if arm.closed_form:
        near = _closed_form_near(arm, pose, target_r, q)
        if (
            near is not None
            and near.position_error <= position_tol
            and near.orientation_error <= orientation_tol
        ):
            return near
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
