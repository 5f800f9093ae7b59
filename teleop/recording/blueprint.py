"""The run's layout in the viewer: a column per site (its drawing, the coordination plot, tabs of
the rest) and one for the link (monitor states, delays, ages, events)."""

from teleop.recording.entities import series_names, series_owners
from teleop.results import trajectory


def make_blueprint(scheme):
    """The run's layout: a column per site (its drawing, the coordination plot, tabs of the rest)
    and one for the link (monitor states, delays, ages, events)."""
    import rerun as rr
    import rerun.blueprint as rrb

    cols = {site: trajectory.columns(scheme, site) for site in ("leader", "follower")}
    owners = {**series_owners("leader", cols["leader"]), **series_owners("follower", cols["follower"])}
    names = {**series_names("leader", cols["leader"]), **series_names("follower", cols["follower"])}

    def ts(name, *picks):
        """picks: entity paths (all their series) or (path, columns) pairs (only those series)."""
        contents, overrides = [], {}
        for pick in picks:
            path, cols = (pick, None) if isinstance(pick, str) else pick
            contents.append(path)
            if cols is not None and path in owners:
                overrides[path] = rr.SeriesLines(names=names[path], visible_series=[o in cols for o in owners[path]])
        return rrb.TimeSeriesView(name=name, contents=contents, overrides=overrides or None)

    def others(site):
        return [ts(f"{site}: other columns", f"/{site}/other")] if f"/{site}/other" in owners else []

    trail = {"/follower/top/trail": rrb.VisibleTimeRanges(
        timeline="sim_time", range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                 end=rrb.TimeRangeBoundary.cursor_relative()))}
    link_cols = {k: [n for n, _ in f] for k, f in trajectory.LINK_FIELDS.items()}
    leader = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial3DView(name="leader: the arm", origin="/leader/arm",
                              eye_controls=rrb.EyeControls3D(position=[0.45, -0.35, 0.25], look_target=[0.0, 0.0, -0.05],
                                                             eye_up=[0.0, 0.0, 1.0])),
            ts("leader: q_m, k_g q_m against z_s(t − d1)", "/leader/coordination"),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("τ_m and its parts", ("/leader/torques", ["tau_m", "tau_K", "tau_nn", "tau_delta", "tau_damp"])),
            ts("τ_h", ("/leader/torques", ["tau_h"])),
            ts("e_m, r_m", ("/leader/errors", ["e_m", "r_m"])),
            ts("q̇_m", ("/leader/errors", ["qdot_m"])),
            ts("‖Ŵ_m‖", ("/leader/errors", ["W_m_norm"])),
            *others("leader"),
            active_tab=0),
        name="leader")
    follower = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(name="follower: top view (trail, body, slip)", origin="/follower/top", overrides=trail),
            ts("follower: v_s, z_s against k_g q_m(t − d2)", "/follower/coordination"),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("u_s and its parts", ("/follower/forces", ["u_s", "u_K", "u_nn", "u_delta", "u_damp"])),
            ts("e_s, r_s", ("/follower/errors", ["e_s", "r_s"])),
            ts("ż_s, v_y", ("/follower/errors", ["zdot_s"]), ("/follower/motion", ["v_y"])),
            ts("f_e", ("/follower/forces", ["f_e"])),
            ts("μ_c, μ_v", ("/follower/motion", ["mu_c", "mu_v"])),
            ts("‖Ŵ_s‖", ("/follower/errors", ["W_s_norm"])),
            *others("follower"),
            active_tab=0),
        name="follower")
    link = rrb.Vertical(
        rrb.StateTimelineView(name="link monitor", contents=["/leader/link_state", "/follower/link_state"]),
        ts("delay: imposed (sites, proxy), achieved (proxy)", ("/leader/link", link_cols[1][:1]),
           ("/follower/link", link_cols[2][:1]), "/netem/d1/imposed", "/netem/d2/imposed", "/netem/d1/achieved",
           "/netem/d2/achieved"),
        ts("age of the sample held", ("/leader/link", link_cols[1][1:2]), ("/follower/link", link_cols[2][1:2])),
        ts("channel energy observed (< 0: the link generated energy)", ("/leader/channel", ["E_obs1"]),
           ("/follower/channel", ["E_obs2"])),
        rrb.TextLogView(name="events", contents=["/leader/events", "/follower/events", "/netem/events"]),
        row_shares=[1, 2, 2, 2, 2],
        name="link")
    return rrb.Blueprint(rrb.Horizontal(leader, follower, link, column_shares=[2, 2, 1.4]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"))
