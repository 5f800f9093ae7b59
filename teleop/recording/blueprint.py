"""The run's layout in the viewer: a column per site (its drawing, the coordination plot, tabs of
the rest) and one for the link (monitor states, delays, ages, events).

Every plot draws exactly the series it names, one SeriesLines visualizer per series reading that
series' field of its entity (entities.Series), with the series' own name and a colour of its own in
the plot, so its legend lists those and nothing else. The time axis: the whole run for a recording
opened after the run (save), the last LIVE_WINDOW_S before the cursor for a live view (connect,
spawn)."""

from teleop.recording import entities
from teleop.results import trajectory

# What each site's coordination plot shows (the paper's comparison): the leader's q_m, k_g q_m
# and the z_s(t − d1) its controller used; the follower's z_s, v_s and k_g q_m(t − d2).
COORDINATION = {"leader": ("q_m", entities.DERIVED_OWNER, *entities.COORDINATION_USED),
                "follower": ("z_s", "v_s", entities.DERIVED_OWNER)}
LIVE_WINDOW_S = 20.0        # a live view's plots show this much of the run before the cursor
# A plot's series in order take these colours (Tableau 10: told apart on the light and the dark
# theme); a plot has at most ten series (τ_m and its four parts, two joints each).
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def picked(series: list[entities.Series], picks) -> list[entities.Series]:
    """The series of an entity a plot shows: those whose column (Series.owner) or whose own name
    is among picks."""
    return [s for s in series if s.owner in picks or s.name in picks]


# The link's plots (delay, age, channel energy) oscillate for the whole run: a legend, a box in a
# corner of its plot (the only places the viewer offers), would hide their peaks. They have none:
# each series takes a fixed colour, named in the plot's title (the series' names show on hover).
# d1 is blue and d2 orange wherever they are drawn. In the delay plot the sites' own imposed delay
# is a wide pale band of its direction's colour, under the line of the delay the proxy (or
# teleop simulate's link) imposed (the two agree: the same profile, the same epochs; the viewer
# draws a plot's entities in the order of their paths, the proxy's after the sites'), and the
# delay it achieved is green (d1), red (d2).
LINK_COLOURS = {"d1": PALETTE[0], "d2": PALETTE[1]}
PALE = {"d1": (174, 199, 232), "d2": (255, 187, 120)}       # the light pair of each, Tableau 20
ACHIEVED = {"d1": PALETTE[2], "d2": PALETTE[3]}
BAND_WIDTH, LINE_WIDTH = 6.0, 1.5                             # the sites' band's and a line's [ui points]

# The delay plot's title, by what the run records of its link (entities.RUN_KINDS).
DELAY_TITLES = {"simulate": "delay [s]: imposed d1 blue, d2 orange; achieved green, red",
                "realtime": "delay [s]: imposed d1 blue, d2 orange; achieved green, red",
                "lockstep": "delay [s]: imposed d1 blue, d2 orange (sites: pale)",
                "direct": "delay [s]: imposed at the sites, d1 blue, d2 orange"}
AGE_TITLE = "age of the sample held [s]: age1 blue, age2 orange"
ENERGY_TITLE = "channel energy [J] (< 0 generated): E_obs1 blue, E_obs2 orange"


def all_series(scheme, kind: str = "realtime") -> dict[str, list[entities.Series]]:
    """{entity path: its series} of every series entity of a run under the scheme, of the kind
    (entities.RUN_KINDS): the sites' always; the proxy's of a launch through it; the link's of
    teleop simulate; the operator's (a run with a live source only records it)."""
    out = {entities.path(site): entities.series(site, trajectory.columns(scheme, site)) for site in ("leader", "follower")}
    out[entities.operator_path()] = entities.operator_series()
    for d in ("d1", "d2"):
        if kind in ("lockstep", "realtime"):
            out[entities.netem_path(d)] = entities.direction_series(d, entities.netem_series(kind == "realtime"), "proxy")
        if kind == "simulate":
            out[entities.link_path(d)] = entities.direction_series(d, entities.LINK_SERIES, "link")
    return out


# The operator's panels (a run with a live source): what the person did, what reached the device.
OPERATOR_PANELS = (("operator: axes, enable, q_d", ("axis 0", "axis 1", "enable", "engaged", "q_d 1", "q_d 2")),
                   ("operator: input time, buttons, input latency", ("input time [s]", "buttons (bit i: button i)",
                                                                     "input latency [ms]")))


def make_blueprint(scheme, live: bool = False, kind: str = "realtime", operator: bool = False):
    """The run's layout: a column per site (its drawing, the coordination plot, tabs of the rest)
    and one for the link (monitor states, delays, ages, events). live: the plots follow the cursor
    (a sliding window) instead of showing the whole run; kind: what the run records of its link
    (entities.RUN_KINDS), which the delay plot draws and its title names; operator: the run has a
    live source, whose stream the leader's tabs show (OPERATOR_PANELS)."""
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.blueprint.encodings import VisualizerComponentMapping

    series = all_series(scheme, kind)
    cols = {site: trajectory.columns(scheme, site) for site in ("leader", "follower")}
    other = {site: entities.other_columns(site, c) for site, c in cols.items()}
    window = (rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seconds=-LIVE_WINDOW_S),
                            end=rrb.TimeRangeBoundary.cursor_relative()) if live
              else rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()))

    def line(s: entities.Series, colour, width=None):
        return rr.SeriesLines(names=s.name, colors=[colour], widths=width).visualizer(mappings=[
            VisualizerComponentMapping(target="Scalars:scalars", source_kind="SourceComponent",
                                       source_component=entities.COMPONENT, selector=f".{s.field}")])

    def ts(name, *picks, legend="RightTop", style=None):
        """picks: (entity path, columns or series names); legend: the corner it sits in (where the
        plot is empty in the paper's runs: most signals settle from an early transient, so the top
        right; a norm that grows from 0, the top left), None for none; style(path, series) -> (colour,
        width) where the plot's colours are fixed (the link's), else the palette in order."""
        contents, overrides, k = [], {}, 0
        for path, wanted in picks:
            shown = picked(series[path], wanted)
            contents.append(path)
            overrides[path] = [line(s, *(style(path, s) if style else (PALETTE[(k + i) % len(PALETTE)],)))
                               for i, s in enumerate(shown)]
            k += len(shown)
        shown_legend = rrb.PlotLegend(visible=False) if legend is None else rrb.PlotLegend(corner=legend)
        return rrb.TimeSeriesView(name=name, contents=contents, overrides=overrides, plot_legend=shown_legend,
                                  axis_x=rrb.TimeAxis(view_range=window))

    # Each link series' direction, by its entity: what the leader receives is d1's (d1, age1,
    # E_obs1), what the follower receives d2's; the proxy's and the link's entities are one each.
    direction = {entities.path("leader"): "d1", entities.path("follower"): "d2",
                 **{f(d): d for d in ("d1", "d2") for f in (entities.netem_path, entities.link_path)}}

    def link_style(path: str, s: entities.Series):
        """A link series' colour and width: by its direction and what it is (LINK_COLOURS)."""
        d = direction[path]
        if s.owner == "achieved":
            return ACHIEVED[d], LINE_WIDTH
        if s.owner in ("d1", "d2") and kind != "direct":   # the sites' imposed delay, under the proxy's
            return PALE[d], BAND_WIDTH
        return LINK_COLOURS[d], LINE_WIDTH

    def of(site, *columns):
        """Those series of the site's entity."""
        return entities.path(site), list(columns)

    def others(site):
        return [ts(f"{site}: other columns", of(site, *other[site]))] if other[site] else []

    history = rrb.VisibleTimeRanges(timeline="sim_time", range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()))
    trail = {"/follower/top/trail": history, entities.CONTACTS_PATH: history}
    leader = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial3DView(name="leader: the arm", origin="/leader/arm",
                              eye_controls=rrb.EyeControls3D(position=[0.7, -0.55, 0.4], look_target=[0.0, 0.0, -0.05],
                                                             eye_up=[0.0, 0.0, 1.0])),
            ts("leader: q_m, k_g q_m, z_s(t − d1)", of("leader", *COORDINATION["leader"])),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("τ_m and its parts", of("leader", "tau_m", "tau_K", "tau_nn", "tau_delta", "tau_damp")),
            ts("τ_h", of("leader", "tau_h")),
            ts("e_m, r_m", of("leader", "e_m", "r_m")),
            ts("q̇_m", of("leader", "qdot_m")),
            ts("‖Ŵ_m‖", of("leader", "W_m_norm"), legend="LeftTop"),
            *others("leader"),
            *(ts(name, (entities.operator_path(), list(names))) for name, names in OPERATOR_PANELS if operator),
            active_tab=0),
        name="leader")
    follower = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(name="follower: top view (trail, body, slip, course, contacts)", origin="/follower/top",
                              overrides=trail),
            ts("follower: v_s, z_s, k_g q_m(t − d2)", of("follower", *COORDINATION["follower"])),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("u_s and its parts", of("follower", "u_s", "u_K", "u_nn", "u_delta", "u_damp")),
            ts("e_s, r_s", of("follower", "e_s", "r_s")),
            ts("ż_s, v_y", of("follower", "zdot_s", "v_y")),
            ts("f_e", of("follower", "f_e")),
            ts("contact: F_n, f_ey, n_c", of("follower", "f_n", "f_ey", "n_c")),
            ts("μ_c, μ_v", of("follower", "mu_c", "mu_v")),
            ts("‖Ŵ_s‖", of("follower", "W_s_norm"), legend="LeftTop"),
            *others("follower"),
            active_tab=0),
        name="follower")
    link = rrb.Vertical(
        rrb.StateTimelineView(name="link monitor", contents=["/leader/link_state", "/follower/link_state"]),
        ts(DELAY_TITLES[kind],
           *((path, ["imposed", "achieved"]) for path in series if path not in map(entities.path, ("leader", "follower"))),
           of("leader", "d1"), of("follower", "d2"), legend=None, style=link_style),
        ts(AGE_TITLE, of("leader", "age1"), of("follower", "age2"), legend=None, style=link_style),
        ts(ENERGY_TITLE, of("leader", "E_obs1"), of("follower", "E_obs2"), legend=None, style=link_style),
        rrb.TextLogView(name="events", contents=["/leader/events", "/follower/events", "/netem/events"]),
        row_shares=[1.4, 2, 2, 2, 2],
        name="link")
    return rrb.Blueprint(rrb.Horizontal(leader, follower, link, column_shares=[2, 2, 1.8]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"))
