"""The operator's arm: the spring-damper toward q_d, its clamp, and what the clamp keeps."""

import math

from hypothesis import given, strategies as st

from teleop.operator.hand import HandParams, hand_torque

HP = HandParams(K_h=(4.0, 4.0), B_h=(0.2, 0.2), tau_max=4.0)
angle = st.floats(-10.0, 10.0)
rate = st.floats(-50.0, 50.0)
pair = st.tuples(angle, angle)


def test_inside_the_clamp_it_is_the_spring_damper_and_its_damping():
    tau, D = hand_torque(HP, (0.3, -0.2), (0.1, 0.1), (0.5, -1.0))
    assert tau == (4.0 * (0.3 - 0.1) - 0.2 * 0.5, 4.0 * (-0.2 - 0.1) - 0.2 * -1.0)
    assert D == (0.2, 0.2)


@given(pair, pair, st.tuples(rate, rate))
def test_the_clamp_bounds_the_norm_and_keeps_the_direction(q_d, q, qd):
    tau, D = hand_torque(HP, q_d, q, qd)
    raw = [HP.K_h[i] * (q_d[i] - q[i]) - HP.B_h[i] * qd[i] for i in range(2)]
    norm = math.hypot(*tau)
    assert norm <= HP.tau_max * (1 + 1e-12), (q_d, q, qd, tau)
    assert abs(tau[0] * raw[1] - tau[1] * raw[0]) <= 1e-9 * (1 + math.hypot(*raw)) ** 2   # parallel
    assert tau[0] * raw[0] + tau[1] * raw[1] >= 0.0                                         # not reversed
    assert all(0.0 <= D[i] <= HP.B_h[i] for i in range(2))
    if math.hypot(*raw) <= HP.tau_max:
        assert tau == (raw[0], raw[1])


@given(pair, st.tuples(rate, rate))
def test_held_where_intended_the_arm_only_dissipates(q, qd):
    """At q_d = q the torque is damping alone: its power on the device, τ_h · q̇_m, is never positive."""
    tau, _ = hand_torque(HP, q, q, qd)
    assert tau[0] * qd[0] + tau[1] * qd[1] <= 0.0


@given(pair, pair)
def test_at_rest_the_spring_pulls_each_joint_toward_its_intended_position(q_d, q):
    tau, _ = hand_torque(HP, q_d, q, (0.0, 0.0))
    for i in range(2):
        assert tau[i] == 0.0 if q_d[i] == q[i] else math.copysign(1.0, tau[i]) == math.copysign(1.0, q_d[i] - q[i])
