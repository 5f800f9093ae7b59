"""Which entity and series each row column of a site is recorded as (the blueprint's views pick
series from these)."""

from typing import NamedTuple

from teleop.results import trajectory


# Series of the link's plots, where both sites' are drawn together: named with their site.
_AT_SITE = {n for fields in (*trajectory.LINK_FIELDS.values(), *trajectory.CHANNEL_FIELDS.values())
            for n, width in fields if width == 1}
# The paper's symbols for the row columns that have one (the plots' titles and docs/recording.md
# use them); a column not here is named as it is in trajectory.npz.
SYMBOLS = {"qdot_m": "q̇_m", "tau_m": "τ_m", "tau_K": "τ_K", "tau_nn": "τ_nn", "tau_delta": "τ_δ",
           "tau_damp": "τ_damp", "tau_h": "τ_h", "W_m_norm": "‖Ŵ_m‖", "zdot_s": "ż_s", "u_delta": "u_δ",
           "mu_c": "μ_c", "mu_v": "μ_v", "W_s_norm": "‖Ŵ_s‖", "f_n": "F_n"}


def _series_names(site: str, name: str, width: int) -> list[str]:
    symbol = SYMBOLS.get(name, name)
    if name in _AT_SITE:
        return [f"{symbol} ({site})"]
    if width == 1:
        return [symbol]
    if name == "pose":
        return ["x", "y", "φ"]
    if name.startswith("used"):     # the remote signal the controller used: z_s(t − d1), q_m(t − d2)
        k = name[len("used"):]
        base = ("z_s", "ż_s") if site == "leader" else ("q_m", "q̇_m")
        return [f"{b}(t−d{k}) {i}" for b in base for i in (1, 2)]
    if name == "n_c":               # the contact's normal, in the world frame
        return ["n_c x", "n_c y"]
    if width == 2:
        return [f"{symbol} {i}" for i in ((1, 2) if site == "leader" else ("v", "ω"))]
    return [f"{symbol} {i}" for i in range(width)]


# A site's row columns are one entity, /<site>/series: every column in row order, then the
# derived series (DERIVED). Each entity costs every row its row id and timestamps (16 + 8, + 8 in
# real time, bytes): one entity per plot (eleven per-tick entities, 2026-12-15) made a 5 s
# recording 3.64 MB where one entity per site makes it 2.43, and cost a chunk per entity per
# block. A row is one struct (COMPONENT) with a float64 field per series (Series.field), so a
# plot draws exactly the series it names: a SeriesLines visualizer per series, reading its field
# (blueprint.py). (As k instances of one Scalars component, a plot could only hide the others,
# and the viewer's legend lists the hidden series of every entity in the plot.) PLOTS names the
# plots' columns; the link columns (trajectory.LINK_FIELDS) and the channel (the site's channel
# port and the channel energy it observes, teleop/link/exchange.py) have plots of their own, and
# a column in none of these (a scheme's own signals) is plotted under "other", so a new column is
# recorded without a change here.
PLOTS = {
    "leader": (("coordination", ("q_m",)),
               ("torques", ("tau_m", "tau_K", "tau_nn", "tau_delta", "tau_damp", "tau_h")),
               ("errors", ("e_m", "r_m", "qdot_m", "W_m_norm")),
               ("channel", ("f_ch_m", "wave_m", "E_obs1"))),
    "follower": (("coordination", ("z_s", "v_s")),
                 ("forces", ("u_s", "u_K", "u_nn", "u_delta", "u_damp", "f_e")),
                 ("errors", ("e_s", "r_s", "zdot_s", "W_s_norm")),
                 ("motion", ("pose", "v_y", "mu_c", "mu_v")),
                 ("contact", ("f_n", "f_ey", "n_c")),
                 ("channel", ("v_ch_s", "f_ch_s", "wave_s", "E_obs2"))),
}
# Series appended to the site's entity (computed from the row): the paper's comparison, in the
# coordination plot. The z_s(t − d1) the leader's plot draws against k_g q_m is the one its
# controller used, used1's first two series (COORDINATION_USED; a derived copy of them cost
# 0.33 MB of a 57 MB recording of 100 s).
DERIVED = {"leader": ("k_g q_m 1", "k_g q_m 2"),
           "follower": ("k_g q_m(t−d2) v", "k_g q_m(t−d2) ω")}
COORDINATION_USED = tuple(_series_names("leader", "used1", 4)[:2])
DERIVED_OWNER = "derived"
# The proxy's per-message series, an entity per direction: the imposed delay [s], the drops so
# far and, in real time, the achieved delay [s] (NaN for a message not forwarded;
# teleop/recording/netemlog.py). A lockstep proxy forwards at once: no achieved delay to record.
# `teleop simulate`'s link series (runs.record_link): imposed and achieved delay.
NETEM_SERIES = ("imposed", "dropped", "achieved")
NETEM_LOCKSTEP_SERIES = NETEM_SERIES[:2]
LINK_SERIES = ("imposed", "achieved")
# What a run records of its link beside the sites' own delays: teleop simulate, a launch through
# the proxy (lockstep or real time), a direct launch (no proxy).
RUN_KINDS = ("simulate", "lockstep", "realtime", "direct")


def netem_series(realtime: bool) -> tuple[str, ...]:
    """The series of the proxy's entity of a direction, by clock."""
    return NETEM_SERIES if realtime else NETEM_LOCKSTEP_SERIES


# The leader's operator stream (teleop/operator/stream.py), a live source's runs only, an entity of
# its own (operator_path): (field, name) per series. Axes 0-3 (NaN where the input has fewer), the
# buttons as one number (bit i set: button i held), enable and engaged as 0/1.
OPERATOR_SERIES = (("input_t", "input time [s]"), *((f"axis_{i}", f"axis {i}") for i in range(4)),
                   ("buttons", "buttons (bit i: button i)"), ("enable", "enable"), ("engaged", "engaged"),
                   ("q_d_1", "q_d 1"), ("q_d_2", "q_d 2"), ("latency_ms", "input latency [ms]"))
OPERATOR_OWNER = "operator"
# The component every series entity holds: a struct per row, one float64 field per series.
ARCHETYPE, COMPONENT = "series", "series:values"


class Series(NamedTuple):
    """One series of an entity: its struct field (COMPONENT), the name a plot's legend shows, and
    the row column (or DERIVED_OWNER) it comes from."""

    field: str
    name: str
    owner: str


def path(site: str) -> str:
    """The entity of a site's row columns."""
    return f"/{site}/series"


# The course in the follower's top view (static, from [task]; teleop/recording/sitelog.py), and
# the contacts: a point where the robot touches an obstacle, at the drawings' rate.
COURSE_PATHS = ("/follower/top/course/line", "/follower/top/course/gates", "/follower/top/course/goal",
                "/follower/top/course/circles", "/follower/top/course/walls")
CONTACTS_PATH = "/follower/top/contacts"


def netem_path(direction: str) -> str:
    """The entity of the proxy's messages of a direction (NETEM_SERIES)."""
    return f"/netem/{direction}/messages"


def link_path(direction: str) -> str:
    """The entity of `teleop simulate`'s delays of a direction (LINK_SERIES)."""
    return f"/link/{direction}/delay"


def operator_path() -> str:
    """The entity of the leader's operator stream (OPERATOR_SERIES)."""
    return "/leader/operator"


def operator_series() -> list[Series]:
    return [Series(field, name, OPERATOR_OWNER) for field, name in OPERATOR_SERIES]


def _field(owner: str, width: int, i: int) -> str:
    """A series' struct field: its column, and its index from 1 if the column has several (the
    viewer's selector reads plain identifiers: no spaces, no Greek)."""
    return owner if width == 1 else f"{owner}_{i + 1}"


def series(site: str, columns) -> list[Series]:
    """The series of a site's entity, in order: every row column's, then DERIVED."""
    out = [Series(_field(name, width, i), n, name)
           for name, width in columns for i, n in enumerate(_series_names(site, name, width))]
    return out + [Series(_field(DERIVED_OWNER, len(DERIVED[site]), i), n, DERIVED_OWNER)
                  for i, n in enumerate(DERIVED[site])]


def direction_series(direction: str, names, source: str) -> list[Series]:
    """The series of a direction's entity (netem_path: NETEM_SERIES, source "proxy"; link_path:
    LINK_SERIES, source "link"), named with the direction and the source ("d1 imposed (proxy)")."""
    return [Series(n, f"{direction} {n} ({source})", n) for n in names]


def series_of(site: str, columns) -> dict[str, tuple[str, slice]]:
    """Where each row column is recorded: {column: (entity path, its series in that entity)}."""
    out, i = {}, 0
    for name, width in columns:
        out[name] = (path(site), slice(i, i + width))
        i += width
    return out


def series_names(site: str, columns) -> list[str]:
    """The names of the site entity's series, in order."""
    return [s.name for s in series(site, columns)]


def other_columns(site: str, columns) -> list[str]:
    """The row columns in no plot of PLOTS and not the link's (trajectory.LINK_FIELDS)."""
    link = {n for fields in trajectory.LINK_FIELDS.values() for n, _ in fields}
    named = {n for _, names in PLOTS[site] for n in names}
    return [name for name, _ in columns if name not in named and name not in link]
