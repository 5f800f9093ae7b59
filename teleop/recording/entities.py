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


# Entities of a site's row columns: one per plot, so a block costs a handful of chunks (a chunk
# costs ~0.1-0.2 ms whatever its length: one entity per column would be two dozen per block).
# The link columns (trajectory.LINK_FIELDS) go to "link"; "channel" holds the site's channel port
# and the channel energy it observes (teleop/link/exchange.py); a column in none of these (a
# scheme's own signals) goes to "other", so a new column is recorded without a change here.
GROUPS = {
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
# Series appended to the coordination entity (computed from the row): the paper's comparison.
DERIVED = {"leader": ("k_g q_m 1", "k_g q_m 2", "z_s(t−d1) 1", "z_s(t−d1) 2"),
           "follower": ("k_g q_m(t−d2) v", "k_g q_m(t−d2) ω")}


def column_groups(site: str, columns) -> list[tuple[str, list[tuple[str, int]]]]:
    """[(entity path, [(column, width), ...]), ...] of a site's row columns."""
    link = {n for fields in trajectory.LINK_FIELDS.values() for n, _ in fields}
    named = {n: g for g, names in GROUPS[site] for n in names}
    out: dict[str, list] = {g: [] for g, _ in GROUPS[site]}
    for name, width in columns:
        group = "link" if name in link else named.get(name, "other")
        out.setdefault(group, []).append((name, width))
    return [(f"/{site}/{g}", cols) for g, cols in out.items() if cols]


def series_of(site: str, columns) -> dict[str, tuple[str, slice]]:
    """Where each row column is recorded: {column: (entity path, its series in that entity)}."""
    out = {}
    for path, cols in column_groups(site, columns):
        i = 0
        for name, width in cols:
            out[name] = (path, slice(i, i + width))
            i += width
    return out


def series_names(site: str, columns) -> dict[str, list[str]]:
    """{entity path: the names of its series} (SeriesLines)."""
    return {path: [n for name, width in cols for n in _series_names(site, name, width)]
            + (list(DERIVED[site]) if path.endswith("/coordination") else []) for path, cols in column_groups(site, columns)}


def series_owners(site: str, columns) -> dict[str, list[str]]:
    """{entity path: the row column (or "derived") each of its series comes from}."""
    out = {}
    for path, cols in column_groups(site, columns):
        owners = [name for name, width in cols for _ in range(width)]
        out[path] = owners + (["derived"] * len(DERIVED[site]) if path.endswith("/coordination") else [])
    return out
