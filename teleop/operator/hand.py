"""The operator's arm on the leader device: a spring-damper pulling the device toward the
position the person intends (the lumped second-order hand of Hasser & Cutkosky 2002 without its
inertia, which the device's own θ terms dominate at these gains).

    τ_h = K_h (q_d − q_m) − B_h q̇_m,   then   τ_h ← τ_h min(1, τ_max / ‖τ_h‖)

| symbol | unit      | meaning                                                          |
|--------|-----------|------------------------------------------------------------------|
| q_d    | rad       | the intended device position (teleop.operator.mapping)           |
| q_m    | rad       | the device position; q̇_m its velocity [rad/s]                    |
| K_h    | N m/rad   | grip stiffness per joint, diagonal                               |
| B_h    | N m s/rad | grip damping per joint, diagonal                                 |
| τ_max  | N m       | the clamp: ‖τ_h‖ ≤ τ_max whatever the intent and the device do   |

The clamp scales the vector, so its direction is kept and the bound is on the Euclidean norm,
the norm τ̄_h of the δ_m condition of (35) (teleop check states it). Values and references:
docs/operator.md and scenarios/paper.toml [operator].
"""

import math
from typing import NamedTuple

from teleop.kernels.jit import kernel


class HandParams(NamedTuple):
    K_h: tuple[float, float]   # N m/rad
    B_h: tuple[float, float]   # N m s/rad
    tau_max: float             # N m


@kernel(inline="always")
def hand_torque(hp, q_d, q, qd):
    """(τ_h, D): the arm's torque on the device (a pair, N m) and the diagonal of −∂τ_h/∂q̇_m
    (a pair, N m s/rad) for the leader's linearly implicit step. q_d, q, qd: pairs.

    Under the clamp the torque is the unclamped one times s = τ_max/‖τ‖ < 1; D is then B_h s, the
    damping part of that scaled torque (s's own dependence on q̇_m is left out: D only has to be
    nonnegative for the implicit step to stay stable)."""
    t0 = hp.K_h[0] * (q_d[0] - q[0]) - hp.B_h[0] * qd[0]
    t1 = hp.K_h[1] * (q_d[1] - q[1]) - hp.B_h[1] * qd[1]
    norm = math.sqrt(t0 * t0 + t1 * t1)
    s = 1.0 if norm <= hp.tau_max else hp.tau_max / norm
    return (t0 * s, t1 * s), (hp.B_h[0] * s, hp.B_h[1] * s)
