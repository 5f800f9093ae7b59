"""The leader: a 2-DOF manipulator used as haptic device, (1) and (36)-(38), Table 2.

    (1)  M(q) q̈ + C(q, q̇) q̇ + g(q) + F_v q̇ + F_c sgn(q̇) = τ_m + τ_h

| signal | unit  | meaning                                        |
|--------|-------|------------------------------------------------|
| q      | rad   | joint positions [q1, q2]; q2 = 0 hangs down    |
| q̇      | rad/s | joint velocities                               |
| τ_m    | N m   | controller torque (14)                         |
| τ_h    | N m   | operator torque                                |

The paper lists viscous and Coulomb friction in Table 2 but leaves them out of (1); they enter
as above (SPEC §1). Gravity (38) is restoring by default (SPEC §6), `gravity_sign = -1` flips it.
"""

from typing import NamedTuple

import numpy as np

from teleop.kernels.jit import kernel
from teleop.kernels.signals import smooth_sign


class ManipulatorParams(NamedTuple):
    """Table 2 parameters (θ1..θ9) plus the friction smoothing."""

    theta1: float  # kg m²  m1 L1² + J1 + m2 L2²
    theta2: float  # kg m²  m2 l2²
    theta3: float  # kg m²  L1 l2 m2
    theta4: float  # kg m²  m2 l2² + J2
    theta5: float  # N m    l2 m2 g
    f_v1: float  # N m s  θ6 viscous, joint 1
    f_v2: float  # N m s  θ7 viscous, joint 2
    f_c1: float  # N m    θ8 Coulomb, joint 1
    f_c2: float  # N m    θ9 Coulomb, joint 2
    eps_rad_s: float  # rad/s  sgn(q̇) ≈ tanh(q̇/ε)
    gravity_sign: float  # +1: restoring about q2 = 0 (SPEC §6 default)


@kernel(inline="always")
def inertia_matrix(p, q):
    """(36) M(q) = [[θ1 + θ2 sin²q2, θ3 cos q2], [θ3 cos q2, θ4]], returned as (M11, M12, M22)."""
    s2 = np.sin(q[1])
    c2 = np.cos(q[1])
    return p.theta1 + p.theta2 * s2 * s2, p.theta3 * c2, p.theta4


@kernel(inline="always")
def coriolis_matrix(p, q, qd):
    """(37) C(q, q̇), the Christoffel form of (36), so that Ṁ − 2C is skew-symmetric; returned
    by rows ((C11, C12), (C21, C22))."""
    s2 = np.sin(q[1])
    sin_2q2 = np.sin(2.0 * q[1])
    c11 = 0.5 * p.theta2 * qd[1] * sin_2q2
    c12 = -p.theta3 * qd[1] * s2 + 0.5 * p.theta2 * qd[0] * sin_2q2
    c21 = -0.5 * p.theta2 * qd[0] * sin_2q2
    return (c11, c12), (c21, 0.0)


@kernel(inline="always")
def gravity_torque(p, q):
    """(38) g(q) = [0, θ5 sin q2]ᵀ (times gravity_sign), returned as a pair."""
    return 0.0, p.gravity_sign * p.theta5 * np.sin(q[1])


@kernel(inline="always")
def friction_torque(p, qd):
    """F_v q̇ + F_c sgn(q̇) (Table 2, θ6..θ9) and its diagonal slope ∂f/∂q̇, returned as the pairs (f, d)."""
    s1 = smooth_sign(qd[0], p.eps_rad_s)
    s2 = smooth_sign(qd[1], p.eps_rad_s)
    f = (p.f_v1 * qd[0] + p.f_c1 * s1, p.f_v2 * qd[1] + p.f_c2 * s2)
    d = (p.f_v1 + p.f_c1 * (1.0 - s1 * s1) / p.eps_rad_s,   # d tanh(x/ε)/dx = (1 − tanh²)/ε
         p.f_v2 + p.f_c2 * (1.0 - s2 * s2) / p.eps_rad_s)
    return f, d


@kernel
def kinetic_energy(p, q, qd):
    """½ q̇ᵀ M(q) q̇ [J]."""
    M11, M12, M22 = inertia_matrix(p, q)
    return 0.5 * (qd[0] * (M11 * qd[0] + M12 * qd[1]) + qd[1] * (M12 * qd[0] + M22 * qd[1]))


@kernel
def potential_energy(p, q):
    """∫ g dq = θ5 (1 − cos q2) (times gravity_sign) [J]."""
    return p.gravity_sign * p.theta5 * (1.0 - np.cos(q[1]))
