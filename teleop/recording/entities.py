"""Which entity and series each row column of a site is recorded as (the blueprint's views pick
series from these)."""

from teleop.results import trajectory


def _series_names(site: str, name: str, width: int) -> list[str]:
    if width == 1:
        return [name]
    if name == "pose":
        return ["x", "y", "φ"]
    if name.startswith("used"):
        base = ("z_s", "ż_s") if site == "leader" else ("q_m", "q̇_m")
        return [f"{name}: {base[0]} 1", f"{name}: {base[0]} 2", f"{name}: {base[1]} 1", f"{name}: {base[1]} 2"]
    if width == 2:
        return [f"{name} {i}" for i in ((1, 2) if site == "leader" else ("v", "ω"))]
    return [f"{name} {i}" for i in range(width)]


# A site's row columns are one Scalars entity, /<site>/series: every column in row order, then
# the derived series (DERIVED). Each entity costs every row its row id and timestamps (16 + 8,
# + 8 in real time, bytes): one entity per plot (eleven per-tick entities, 2026-12-15) made a 5 s
# recording 3.64 MB where one entity per site makes it 2.43, and cost a chunk per entity per
# block. The viewer's plots pick their series from it (visible_series, blueprint.py): PLOTS
# names them; the link columns (trajectory.LINK_FIELDS) and the channel (the site's channel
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
# far and the achieved delay [s] (teleop/recording/netemlog.py).
NETEM_SERIES = ("imposed", "dropped (count)", "achieved")   # achieved: NaN unless forwarded in real time


def path(site: str) -> str:
    """The entity of a site's row columns."""
    return f"/{site}/series"


def netem_path(direction: str) -> str:
    """The entity of the proxy's messages of a direction (NETEM_SERIES)."""
    return f"/netem/{direction}/messages"


def series_of(site: str, columns) -> dict[str, tuple[str, slice]]:
    """Where each row column is recorded: {column: (entity path, its series in that entity)}."""
    out, i = {}, 0
    for name, width in columns:
        out[name] = (path(site), slice(i, i + width))
        i += width
    return out


def series_names(site: str, columns) -> list[str]:
    """The names of the site entity's series (SeriesLines), in order."""
    return [n for name, width in columns for n in _series_names(site, name, width)] + list(DERIVED[site])


def series_owners(site: str, columns) -> list[str]:
    """The row column (or DERIVED_OWNER) each series of the site's entity comes from."""
    return [name for name, width in columns for _ in range(width)] + [DERIVED_OWNER] * len(DERIVED[site])


def other_columns(site: str, columns) -> list[str]:
    """The row columns in no plot of PLOTS and not the link's (trajectory.LINK_FIELDS)."""
    link = {n for fields in trajectory.LINK_FIELDS.values() for n, _ in fields}
    named = {n for _, names in PLOTS[site] for n in names}
    return [name for name, _ in columns if name not in named and name not in link]
