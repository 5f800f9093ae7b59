"""One direction of the proxy's link (d1: follower -> leader, d2: leader -> follower): the delay
profile, loss model and impairments in force, each change of them an epoch, and the release time
and fate of each message under the versions in force when it arrived."""

from collections import deque
from dataclasses import dataclass

import numpy as np

from netem import impair
from netem.draws import uniform
from netem.impair import Impairments
from netem.loss import STREAMS, LossModel, is_lost
from netem.profiles import DelayProfile


@dataclass
class Direction:
    name: str
    profile: DelayProfile
    loss: LossModel
    seed: int
    bound_s: float
    impair: Impairments = Impairments()
    longest_ns: int = 0   # the longest delay the link imposes (system.longest_delay_s) [ns]
    epoch: int = 0

    def __post_init__(self):
        self.chain = np.zeros(1, np.int64)   # the Gilbert–Elliott state: continuous across changes
        self.ist, self.fst = impair.new_state()   # FIFO, rate link, slots, jitter: likewise
        self.out = np.empty(5, np.int64)
        # (in force from [run clock ns], epoch, delay, loss, impairment kernels, longest delay [ns], profile spec)
        self._versions: deque = deque()
        self._scheduled_epoch = -1
        self.opened: dict | None = None   # set by schedule when its message opened an epoch (Proxy._opened)
        self.set(self.profile, self.loss, self.impair, self.longest_ns, since_ns=0)

    @property
    def prev_release_ns(self) -> int:
        return int(self.ist[impair.S_PREV])

    def set(self, profile: DelayProfile, loss: LossModel, impairments: Impairments, longest_ns: int,
            since_ns: int) -> None:
        """Apply profile, loss and impairments (under which no message is held longer than
        longest_ns) to the messages that arrive from since_ns on (the proxy's run clock); the first
        set is epoch 0, each later one the next epoch."""
        if self._versions:
            self.epoch += 1
        self.profile, self.loss, self.impair, self.longest_ns = profile, loss, impairments, longest_ns
        self._versions.append((since_ns, self.epoch, profile.compiled(), loss.compiled(), impairments.compiled(),
                               longest_ns, profile.spec))

    def describe(self) -> str:
        """The link string in force (profile;loss;impairments)."""
        return ";".join(filter(None, (self.profile.spec, f"loss={self.loss.describe()}", self.impair.describe())))

    def warm_up(self) -> None:
        """Load (or compile) the kernels before the sites can reach us: a first message must not
        wait for a compiler (a compilation holds real-time messages far past their release)."""
        _, _, (code, params, kt, kd), (lcode, lparams, windows), ip, _, _ = self._versions[-1]
        is_lost(lcode, lparams, self.seed, STREAMS[self.name], 0, 0.0, windows, np.zeros(1, np.int64))
        ist, fst = impair.new_state()
        impair.schedule(0, 0, 100, False, self.seed, STREAMS[self.name], code, params, kt, kd, ip, ist, fst,
                        np.empty(5, np.int64))
        uniform(self.seed, STREAMS[self.name], 0, impair.DRAW_BIT)

    def schedule(self, seq: int, send_ns: int, size: int, arrived_ns: int) -> tuple[int, int, int, bool, int, int]:
        """(release time, fate, copy's release or -1, corrupt, copy's fate, epoch) of message seq sent
        at send_ns, size bytes on the wire, under the link in force when it arrived (in real time:
        when the proxy took it, at most a period later); called in arrival order (which the proxy
        may process later, in batches). The first message of an epoch sets `opened`: the epoch,
        the message's time, and the release its messages may be held until whatever their own
        delay, carry_ns (FIFO and the rate link: the previous epoch's last release, or the link busy).
        Every message of the epoch is released by max(its time, carry_ns) + longest_ns."""
        versions = self._versions
        while len(versions) > 1 and versions[1][0] <= arrived_ns:
            versions.popleft()   # arrivals come in order: no later one needs it
        _, epoch, (code, params, kt, kd), (lcode, lparams, windows), ip, longest_ns, spec = versions[0]
        if epoch != self._scheduled_epoch:
            self._scheduled_epoch = epoch
            self.opened = {"kind": "epoch", "direction": self.name, "epoch": epoch, "from_t_ns": send_ns,
                           "carry_ns": int(max(self.ist[impair.S_PREV], self.ist[impair.S_BUSY])),
                           "longest_ns": longest_ns, "profile": spec}
        stream = STREAMS[self.name]
        lost = bool(is_lost(lcode, lparams, self.seed, stream, seq, send_ns * 1e-9, windows, self.chain))
        out = self.out
        impair.schedule(seq, send_ns, size, lost, self.seed, stream, code, params, kt, kd, ip, self.ist, self.fst, out)
        return int(out[0]), int(out[1]), int(out[2]), bool(out[3]), int(out[4]), epoch

    def corrupted(self, seq: int, payload: bytes) -> bytes:
        """payload with one bit flipped, chosen by the message's own draw."""
        bit = int(uniform(self.seed, STREAMS[self.name], seq, impair.DRAW_BIT) * 8 * len(payload))
        flipped = bytearray(payload)
        flipped[bit // 8] ^= 1 << (bit % 8)
        return bytes(flipped)
