"""What differs between the two sites: their plant, controller, message body and exchange function
(teleop/link/exchange.py, with the run's scheme compiled in). The rest of a tick (receive,
supervise, record) is common to both: teleop/site/loop.py."""

import numpy as np

from follower_site import site as fsite
from follower_site import skid_steer
from leader_site import site as lsite
from teleop.config import system
from teleop.kernels import jit
from teleop.link import exchange
from teleop.link import supervision as sv
from teleop.results import trajectory


class Site:
    """What differs between the two sites: their plant, controller, message body and exchange
    function (teleop/link/exchange.py, with the run's scheme compiled in). The rest of a tick
    (receive, supervise, record) is common and below."""

    name: str
    other: str
    inbound: str
    hands = None   # the leader's live operator (teleop/operator/live.py), read before each tick

    def __init__(self, rs, setup, state, exchange_fn, static):
        self.rs, self.setup, self.state, self.c = rs, setup, state, setup.c0.copy()
        self.supervision = system.supervision(rs, self.name)
        self.sup, self.kf = sv.new_state(self.supervision)
        self.chan = np.zeros(exchange.CHAN_WIDTH)
        self.columns = trajectory.columns(rs.laws, self.name)
        self.width = trajectory.width(rs.laws, self.name)
        self._exchange = exchange_fn
        self._call = None   # the exchange for this run's argument types, bound at the first step
        self._static = (*static, self.supervision)   # the exchange arguments fixed over a run

    def mutable(self) -> tuple[np.ndarray, ...]:
        """The arrays a step updates in place: what the warm-up (teleop/site/loop.py) puts back."""
        return self.state, self.c, self.sup, self.kf, self.chan

    def step(self, arrived, n_arrived, held, t0, h, n_sub, alive, prof, age, due, used, ev, row, out):
        """One exchange tick after the receive: teleop.link.exchange, one compiled call. The first
        call (the warm-up's, teleop/site/loop.py) binds the exchange compiled for its arguments'
        types (teleop.kernels.jit.direct); every tick passes the same arrays and numbers of the
        same kinds."""
        args = (arrived, n_arrived, held, self.state, self.c, *self._static, self.sup, self.kf, self.chan, t0, h,
                n_sub, alive, prof[0], prof[1], prof[2], prof[3], age, due, used, ev, row, out)
        if self._call is None:
            self._call = jit.direct(self._exchange, args)
        return self._call(*args)


class Leader(Site):
    name, other, inbound = "leader", "follower", "d1"

    def __init__(self, rs):
        S = system.leader(rs)
        super().__init__(rs, S, S.x0.copy(), exchange.exchanges(rs.laws)[0],
                         (S.plant, S.site, S.control, S.operator_rows))

    def mutable(self):
        return (*super().mutable(), self.setup.site.pilot.state)   # the course pilot's estimate

    def outgoing(self, out):
        lsite.outgoing(self.state, self.setup.site, out)

    def initial_remote(self, out):
        other = system.follower(self.rs)
        fsite.outgoing(other.s0, other.site, out)


class Follower(Site):
    name, other, inbound = "follower", "leader", "d2"

    def __init__(self, rs):
        S = system.follower(rs)
        super().__init__(rs, S, S.s0.copy(), exchange.exchanges(rs.laws)[1],
                         (S.plant, S.site, S.control, S.f_e_windows))

    def outgoing(self, out):
        fsite.outgoing(self.state, self.setup.site, out)

    def truth(self, t: float, d2_s: float) -> dict:
        """The follower's own report for the operator's console (teleop/operator/live.py), sent on
        its status key, which the proxy forwards without the emulated link: its true pose
        [x, y, φ] and velocity [v, ω], d2 now (the newest leader sample's achieved delay [s]; None
        before one) and its link state."""
        s, P = self.state, skid_steer
        return {"kind": "truth", "t": t, "pose": [float(s[P.X]), float(s[P.Y]), float(s[P.PHI])],
                "v": [float(s[P.V]), float(s[P.OMEGA])], "d2": d2_s if d2_s == d2_s else None,
                "link": sv.STATES[int(sv.link_state(self.sup))]}

    def initial_remote(self, out):
        other = system.leader(self.rs)
        lsite.outgoing(other.x0, other.site, out)



