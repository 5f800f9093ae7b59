"""The person at the controls: the human-arm model that turns an intent into τ_h, the mapping from
a device's axes to that intent, and the safety rules between them.

    teleop.operator.hand     τ_h = K_h (q_d − q_m) − B_h q̇_m, clamped (the arm on the device)
    teleop.operator.mapping  axes → q_d: deadzone, expo, scale, inversion; device profiles
    teleop.operator.safety   enable (dead-man), input timeout, no restart after a safe stop

These modules are pure: no clock, no thread, no I/O but a profile file's read. A live source (a
browser console, a gamepad, a replay) feeds them timestamped samples; the leader's tick integrates
the arm model at its fine step (docs/operator.md).
"""

from teleop.errors import UserError


class OperatorError(UserError):
    """Bad operator settings or input: the message names what and where."""
