"""The run's layout in the viewer: a column per site (its drawing, the coordination plot, tabs of
the rest) and one for the link (monitor states, delays, ages, events)."""

from teleop.recording import entities
from teleop.results import trajectory


# What each site's coordination plot shows (the paper's comparison): the leader's q_m, k_g q_m
# and the z_s(t − d1) its controller used; the follower's z_s, v_s and k_g q_m(t − d2).
COORDINATION = {"leader": ("q_m", entities.DERIVED_OWNER, *entities.COORDINATION_USED),
                "follower": ("z_s", "v_s", entities.DERIVED_OWNER)}


def visible_series(owners: list[str], names: list[str], picks) -> list[bool]:
    """Which series of an entity a plot shows: those whose column (owners, entities.series_owners)
    or whose own name (names) is among picks."""
    return [o in picks or n in picks for o, n in zip(owners, names)]


def make_blueprint(scheme):
    """The run's layout: a column per site (its drawing, the coordination plot, tabs of the rest)
    and one for the link (monitor states, delays, ages, events)."""
    import rerun as rr
    import rerun.blueprint as rrb

    cols = {site: trajectory.columns(scheme, site) for site in ("leader", "follower")}
    owners = {entities.path(site): entities.series_owners(site, c) for site, c in cols.items()}
    names = {entities.path(site): entities.series_names(site, c) for site, c in cols.items()}
    for d in ("d1", "d2"):
        owners[entities.netem_path(d)] = list(entities.NETEM_SERIES)
        names[entities.netem_path(d)] = [f"{d} {n}" for n in entities.NETEM_SERIES]
    other = {site: entities.other_columns(site, c) for site, c in cols.items()}

    def ts(name, *picks):
        """picks: entity paths (all their series) or (path, names) pairs: only the series of those
        columns (or DERIVED_OWNER) and those series by name."""
        contents, overrides = [], {}
        for pick in picks:
            path, cols = (pick, None) if isinstance(pick, str) else pick
            contents.append(path)
            if cols is not None and path in owners:
                overrides[path] = rr.SeriesLines(names=names[path], visible_series=visible_series(owners[path], names[path], cols))
        return rrb.TimeSeriesView(name=name, contents=contents, overrides=overrides or None)

    def of(site, *columns):
        """Those series of the site's entity."""
        return entities.path(site), list(columns)

    def others(site):
        return [ts(f"{site}: other columns", of(site, *other[site]))] if other[site] else []

    trail = {"/follower/top/trail": rrb.VisibleTimeRanges(
        timeline="sim_time", range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                 end=rrb.TimeRangeBoundary.cursor_relative()))}
    leader = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial3DView(name="leader: the arm", origin="/leader/arm",
                              eye_controls=rrb.EyeControls3D(position=[0.45, -0.35, 0.25], look_target=[0.0, 0.0, -0.05],
                                                             eye_up=[0.0, 0.0, 1.0])),
            ts("leader: q_m, k_g q_m against z_s(t − d1)", of("leader", *COORDINATION["leader"])),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("τ_m and its parts", of("leader", "tau_m", "tau_K", "tau_nn", "tau_delta", "tau_damp")),
            ts("τ_h", of("leader", "tau_h")),
            ts("e_m, r_m", of("leader", "e_m", "r_m")),
            ts("q̇_m", of("leader", "qdot_m")),
            ts("‖Ŵ_m‖", of("leader", "W_m_norm")),
            *others("leader"),
            active_tab=0),
        name="leader")
    follower = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(name="follower: top view (trail, body, slip)", origin="/follower/top", overrides=trail),
            ts("follower: v_s, z_s against k_g q_m(t − d2)", of("follower", *COORDINATION["follower"])),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("u_s and its parts", of("follower", "u_s", "u_K", "u_nn", "u_delta", "u_damp")),
            ts("e_s, r_s", of("follower", "e_s", "r_s")),
            ts("ż_s, v_y", of("follower", "zdot_s", "v_y")),
            ts("f_e", of("follower", "f_e")),
            ts("μ_c, μ_v", of("follower", "mu_c", "mu_v")),
            ts("‖Ŵ_s‖", of("follower", "W_s_norm")),
            *others("follower"),
            active_tab=0),
        name="follower")
    link = rrb.Vertical(
        rrb.StateTimelineView(name="link monitor", contents=["/leader/link_state", "/follower/link_state"]),
        ts("delay: imposed (sites, proxy), achieved (proxy)", of("leader", "d1"), of("follower", "d2"),
           (entities.netem_path("d1"), ["imposed", "achieved"]), (entities.netem_path("d2"), ["imposed", "achieved"])),
        ts("age of the sample held", of("leader", "age1"), of("follower", "age2")),
        ts("channel energy observed (< 0: the link generated energy)", of("leader", "E_obs1"),
           of("follower", "E_obs2")),
        rrb.TextLogView(name="events", contents=["/leader/events", "/follower/events", "/netem/events"]),
        row_shares=[1, 2, 2, 2, 2],
        name="link")
    return rrb.Blueprint(rrb.Horizontal(leader, follower, link, column_shares=[2, 2, 1.4]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"))
