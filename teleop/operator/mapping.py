"""From a device's axes to the intended device position q_d.

Two channels, drive and turn, each read from one device axis a ∈ [−1, 1] and shaped in this
order:

    a ← −a                               if inverted (a gamepad's stick reads −1 pushed forward)
    a ← 0                                if |a| ≤ d (deadzone d ∈ [0, 1))
      ← sgn(a) (|a| − d) / (1 − d)       else (the edge of the deadzone maps to 0, the stop to 1)
    a ← (1 − e) a + e a³                 expo e ∈ [0, 1]: finer control near the centre
    u = clip(s a, −1, 1)                 scale s ∈ (0, 1]

and q_d = u v_max / k_g: the follower's velocity reference is k_g q_m (leader position → follower
velocity), so a centred stick asks for the robot at rest and full deflection for v_max, the
scenario's largest velocity command [m/s, rad/s], once the device has settled at q_d. Each step
is odd and nondecreasing in a, so the whole map is: the robot never goes backward for a push
forward, and the two sides of the stick are mirror images.

The console's keyboard stands in for a stick (`Keys`): each of its four actions (forward, back,
left, right) is bound to keys, named by their KeyboardEvent.code ("KeyW", "ArrowUp"), and a held
key deflects the drive or turn channel fully, as a stick at its stop would.

The settings come from the scenario's [operator] table or from a device profile file (TOML with
the same keys, `profile = "FILE"`), which replaces the table's mapping keys it names.
"""

import math
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from teleop.kernels.jit import kernel
from teleop.operator import OperatorError

CHANNELS = ("drive", "turn")
# The keys a device profile may set: each a pair [drive, turn], but enable_button and keys.
PROFILE_KEYS = ("axes", "invert", "deadzone", "expo", "scale", "enable_button", "keys")
ACTIONS = ("forward", "back", "left", "right")   # the order of [operator] keys
# A KeyboardEvent.code: letters and digits ("KeyW", "ArrowUp", "Numpad8"). Tab and Escape are the
# page's own (moving the focus, cancelling a rebinding).
_CODE = re.compile(r"[A-Za-z][A-Za-z0-9]{0,31}")
_RESERVED = ("Tab", "Escape")


@dataclass(frozen=True)
class Keys:
    """The console's keys: for each action (ACTIONS), the KeyboardEvent.code values bound to it."""

    forward: tuple[str, ...]
    back: tuple[str, ...]
    left: tuple[str, ...]
    right: tuple[str, ...]

    def check(self, where: str) -> None:
        seen: dict[str, str] = {}
        for action in ACTIONS:
            codes = getattr(self, action)
            if not codes:
                raise OperatorError(f"{where}: keys: no key for {action}")
            for code in codes:
                if not isinstance(code, str) or not _CODE.fullmatch(code) or code in _RESERVED:
                    raise OperatorError(f"{where}: keys: {code!r} ({action}) is not a key's KeyboardEvent.code such "
                                        "as KeyW or ArrowUp (Tab and Escape are the page's own)")
                if code in seen:
                    raise OperatorError(f"{where}: keys: {code} is bound to both {seen[code]} and {action}")
                seen[code] = action

    def as_dict(self) -> dict[str, list[str]]:
        return {action: list(getattr(self, action)) for action in ACTIONS}


@kernel(inline="always")
def device_position(u0, u1, v_max, k_g):
    """q_d = u v_max / k_g [rad], a pair, for the intent u ∈ [−1, 1]² (every source's last step:
    the stick's, teleop/operator/pilot.py's)."""
    return u0 * v_max[0] / k_g, u1 * v_max[1] / k_g


@dataclass(frozen=True)
class AxisShape:
    """How one channel reads its device axis."""

    axis: int            # -  index of the device axis
    invert: bool         # -  negate the reading first
    deadzone: float      # -  d ∈ [0, 1): readings with |a| ≤ d are 0
    expo: float          # -  e ∈ [0, 1]: (1 − e) a + e a³
    scale: float         # -  s ∈ (0, 1]: the channel's share of v_max

    def check(self, where: str) -> None:
        if self.axis < 0:
            raise OperatorError(f"{where}: axis must be ≥ 0, got {self.axis}")
        if not 0.0 <= self.deadzone < 1.0:
            raise OperatorError(f"{where}: deadzone must be in [0, 1), got {self.deadzone}")
        if not 0.0 <= self.expo <= 1.0:
            raise OperatorError(f"{where}: expo must be in [0, 1], got {self.expo}")
        if not 0.0 < self.scale <= 1.0:
            raise OperatorError(f"{where}: scale must be in (0, 1], got {self.scale}")

    def shape(self, a: float) -> float:
        """u ∈ [−1, 1] for a reading a (a NaN or an out-of-range reading is clipped to [−1, 1]
        first; NaN reads as centred)."""
        a = 0.0 if math.isnan(a) else min(1.0, max(-1.0, a))
        if self.invert:
            a = -a
        mag = abs(a)
        if mag <= self.deadzone:
            return 0.0
        a = math.copysign((mag - self.deadzone) / (1.0 - self.deadzone), a)
        a = (1.0 - self.expo) * a + self.expo * a * a * a
        return min(1.0, max(-1.0, self.scale * a))


@dataclass(frozen=True)
class Mapping:
    """Axes → q_d for both channels, and which button is the enable."""

    drive: AxisShape
    turn: AxisShape
    enable_button: int       # -  index of the button held as the enable (dead-man)
    v_max: tuple[float, float]   # m/s, rad/s  full deflection's velocity command
    k_g: float               # (m/s)/rad  the coupling's scale, [coupling] k_g
    keys: Keys               # -  the console's keyboard

    def check(self, where: str) -> None:
        self.drive.check(f"{where} drive")
        self.turn.check(f"{where} turn")
        self.keys.check(where)
        if self.enable_button < 0:
            raise OperatorError(f"{where}: enable_button must be ≥ 0, got {self.enable_button}")
        if not all(v > 0 for v in self.v_max):
            raise OperatorError(f"{where}: v_max must be positive, got {list(self.v_max)}")
        if not self.k_g > 0:
            raise OperatorError(f"{where}: the coupling's k_g must be positive to steer, got {self.k_g}")

    def intent(self, axes) -> tuple[float, float]:
        """(u_drive, u_turn) ∈ [−1, 1]² from the device's axes (a sequence; an axis the device
        does not have reads as centred)."""
        def read(shape):
            return shape.shape(float(axes[shape.axis])) if shape.axis < len(axes) else 0.0
        return read(self.drive), read(self.turn)

    def q_d(self, axes) -> tuple[float, float]:
        """The intended device position [rad] for the device's axes: u v_max / k_g per channel."""
        u0, u1 = self.intent(axes)
        return device_position.py_func(u0, u1, self.v_max, self.k_g)   # as written: a compiled call costs more

    def enabled(self, buttons) -> bool:
        """Whether the enable button is held in a sequence of button states."""
        return self.enable_button < len(buttons) and bool(buttons[self.enable_button])


def mapping(axes, invert, deadzone, expo, scale, enable_button, v_max, k_g, keys, where: str) -> Mapping:
    """A checked Mapping from a pair [drive, turn] per [operator] key (axes, invert, deadzone, ...)
    and the keys of the four ACTIONS, in order."""
    shapes = [AxisShape(int(axes[i]), bool(invert[i]), float(deadzone[i]), float(expo[i]), float(scale[i]))
              for i in range(2)]
    m = Mapping(shapes[0], shapes[1], int(enable_button), (float(v_max[0]), float(v_max[1])), float(k_g),
                Keys(*(tuple(k) for k in keys)))
    m.check(where)
    return m


def _keys(value, where: str) -> Keys:
    """[forward, back, left, right], each a list of KeyboardEvent.code strings."""
    if not (isinstance(value, list) and len(value) == len(ACTIONS) and all(isinstance(k, list) for k in value)):
        raise OperatorError(f"{where}: keys must be four lists of keys [forward, back, left, right], got {value!r}")
    return Keys(*(tuple(k) for k in value))


def _pair(data: dict, key: str, kind: type, where: str) -> list:
    def fits(v) -> bool:
        if kind is bool or isinstance(v, bool):
            return kind is bool and isinstance(v, bool)
        if kind is int:
            return isinstance(v, int)
        return isinstance(v, (int, float)) and math.isfinite(v)

    value = data[key]
    if not (isinstance(value, list) and len(value) == 2 and all(fits(v) for v in value)):
        names = {bool: "true/false", int: "integers", float: "numbers"}
        raise OperatorError(f"{where}: {key} must be a pair [drive, turn] of {names[kind]}, got {value!r}")
    return [kind(v) for v in value]


def with_profile(m: Mapping, path: str | Path) -> Mapping:
    """The mapping with a device profile file's settings in place of its own. The file is TOML
    with any of PROFILE_KEYS at the top; an unknown key, a bad value or a missing file is an
    OperatorError naming the file and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise OperatorError(f"{path}: no such device profile") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise OperatorError(f"{path}: cannot read the device profile ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise OperatorError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - set(PROFILE_KEYS))
    if unknown:
        raise OperatorError(f"{path}: unknown key '{unknown[0]}' (known: {', '.join(PROFILE_KEYS)})")
    kinds = {"axes": int, "invert": bool, "deadzone": float, "expo": float, "scale": float}
    settings = {key: _pair(data, key, kind, f"{path}") for key, kind in kinds.items() if key in data}
    shapes = {}
    for i, channel in enumerate(CHANNELS):
        shape = getattr(m, channel)
        changes = {("axis" if key == "axes" else key): values[i] for key, values in settings.items()}
        shapes[channel] = replace(shape, **changes)
    enable = data.get("enable_button", m.enable_button)
    if isinstance(enable, bool) or not isinstance(enable, int):
        raise OperatorError(f"{path}: enable_button must be an integer, got {enable!r}")
    keys = _keys(data["keys"], str(path)) if "keys" in data else m.keys
    out = replace(m, enable_button=enable, keys=keys, **shapes)
    out.check(str(path))
    return out
