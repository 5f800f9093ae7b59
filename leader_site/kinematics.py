"""The arm's geometry behind (36)-(38): link lengths from the identified parameters, and the points
of the arm for drawing it. Not used by the control loop; the recording draws the arm with it."""

import numpy as np


def link_lengths(theta2: float, theta3: float, theta5: float, g: float) -> tuple[float, float]:
    """(L1, l2) [m]: link 1's length and link 2's distance to its centre of mass, from
    θ5 = m2 l2 g, θ3 = L1 l2 m2 and θ2 = m2 l2² (Table 2)."""
    m2l2 = theta5 / g
    return theta3 / m2l2, theta2 / m2l2


def arm_points(q: np.ndarray, L1: float, l2: float) -> np.ndarray:
    """(n, 3, 3): base, elbow, link-2 centre of mass of the arm of (36)-(38) for joint angles
    q (n, 2). Joint 1 turns link 1 about the vertical; link 2 swings in the plane across link 1,
    hanging down at q2 = 0 (this is the kinematics whose inertia is (36))."""
    q1, q2 = q[:, 0], q[:, 1]
    c1, s1 = np.cos(q1), np.sin(q1)
    p = np.zeros((len(q), 3, 3))
    p[:, 1, 0], p[:, 1, 1] = L1 * c1, L1 * s1
    p[:, 2, 0] = p[:, 1, 0] - l2 * s1 * np.sin(q2)
    p[:, 2, 1] = p[:, 1, 1] + l2 * c1 * np.sin(q2)
    p[:, 2, 2] = -l2 * np.cos(q2)
    return p
