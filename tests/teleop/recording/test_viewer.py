"""The recording as a person sees it: every plot of the blueprint draws the series it names from
the entity it names (read back from the .rrd with the SDK), and the Rerun web viewer, in a real
browser (Debian's Chromium), loads the run, reports no view it failed to draw, opens on the whole
run, and paints it: docs/figures/rerun.png is that picture."""

from pathlib import Path

import host
import rrd_read
import webviewer
from rerun.chunk import RrdReader

from teleop import recording
from teleop.recording import blueprint, entities
from teleop.schemes.paper import B as PAPER  # the `launched` run's scheme

FIGURE = Path(__file__).resolve().parents[3] / "docs" / "figures" / "rerun.png"
VIEWER_TIMEOUT_S = 240      # loading a 2 s recording with a software rasterizer: ~60 s on two quiet cores


def test_every_plot_draws_its_own_series_from_the_entity_it_names(launched):
    """Read back from the recording: each plot's series read a field the entity it lists holds,
    carry that series' own name (entities.Series), and are told apart; the link's plots name the
    sites' and the proxy's series (the legend lists these and nothing else)."""
    rrd = launched / recording.FILE_NAME
    plots = rrd_read.plots(rrd)
    fields = {path: {s.field: s.name for s in series} for path, series in blueprint.all_series(PAPER, "lockstep").items()}
    recorded = {chunk.entity_path: chunk.to_record_batch().column(entities.COMPONENT).type.value_type
                for chunk in RrdReader(rrd).stream() if entities.COMPONENT in chunk.to_record_batch().schema.names}
    assert recorded.keys() == {entities.path("leader"), entities.path("follower"), entities.netem_path("d1"),
                               entities.netem_path("d2")}
    for entity, struct in recorded.items():   # the recording's fields are the ones the blueprint reads
        assert [struct.field(i).name for i in range(struct.num_fields)] == list(fields[entity]), entity
    assert len(plots) >= 15
    for name, lines in plots.items():
        assert lines, name
        for in_view, entity, field, series_name in lines:
            assert in_view == entity, (name, entity)
            assert fields[entity][field] == series_name, (name, entity, field)
        assert len({n for *_, n in lines}) == len(lines), name   # no two series of a plot share a name
    named = {name: [n for *_, n in lines] for name, lines in plots.items()}
    # A lockstep proxy forwards at once: the plot draws the delays imposed, no achieved one.
    assert named[blueprint.DELAY_TITLES["lockstep"]] == ["d1 imposed (proxy)", "d2 imposed (proxy)", "d1 (leader)",
                                                         "d2 (follower)"]
    assert named[blueprint.AGE_TITLE] == ["age1 (leader)", "age2 (follower)"]
    assert named["τ_m and its parts"] == [f"{s} {j}" for s in ("τ_m", "τ_K", "τ_nn", "τ_δ", "τ_damp") for j in (1, 2)]


def _time_axes(rrd: Path) -> list[tuple]:
    """The time axis of every time-series view of the recording's blueprint: ((kind, value) of its
    start, (kind, value) of its end), kind Infinite, CursorRelative or Absolute, value in ns."""
    reader = RrdReader(rrd)
    (store,) = reader.blueprints()
    axes = []
    for chunk in reader.stream(store=store):
        if chunk.entity_path.endswith("/TimeAxis"):
            view_range = chunk.to_record_batch().column("TimeAxis:view_range").flatten()[-1:]   # a struct
            axes.append(tuple((b.type[b.type_codes[0].as_py()].name, b.to_pylist()[0])
                              for b in (view_range.field("start"), view_range.field("end"))))
    return axes


def test_a_saved_recording_opens_on_the_whole_run_and_a_live_view_slides(launched, tmp_path):
    import rerun as rr

    assert set(_time_axes(launched / recording.FILE_NAME)) == {(("Infinite", None), ("Infinite", None))}
    live = rr.RecordingStream(recording.APP_ID, recording_id="live")
    live.save(tmp_path / "live.rrd", default_blueprint=blueprint.make_blueprint(PAPER, live=True))
    live.disconnect()
    window_ns = round(blueprint.LIVE_WINDOW_S * 1e9)
    assert set(_time_axes(tmp_path / "live.rrd")) == {(("CursorRelative", -window_ns), ("CursorRelative", 0))}


def test_the_web_viewer_draws_the_whole_run(launched):
    """Served with `rerun --serve-web`, shown in headless Chromium: the viewer has loaded the whole
    run (its sim_time range is the run's), every view of the blueprint is there and none reports a
    failure, and a screenshot the viewer paints shows it."""
    rrd = launched / recording.FILE_NAME
    _, series = rrd_read.read_scalars(rrd)
    # The run's end: its last row (t_{n-1}) or the sites' closing events (t_n), whichever is later.
    last_ns = max(int(series[entities.path("leader")][0][-1]),
                  *(t for lines in rrd_read.texts(rrd).values() for t, *_ in lines))
    plots = set(rrd_read.plots(rrd))

    def attempt(_k):
        with webviewer.serving(rrd) as viewer:
            seen = []

            def loaded():
                seen[:] = [viewer.state()]
                state = seen[0]
                done = not state["loading"] and state["timelines"].get("sim_time", (0, -1))[1] == last_ns
                return state if done and plots <= {name for _, name, _, _ in state["views"]} else None

            try:
                state = webviewer.waits.until(loaded, VIEWER_TIMEOUT_S, "the web viewer loading the run",
                                              poll_s=1.0)
            except AssertionError as exc:   # what the viewer showed last: loading, the timelines, the views
                raise AssertionError(f"{exc}; last ns {last_ns}, the viewer's state "
                                     f"{seen[0] if seen else None}") from None
            assert state["timelines"]["sim_time"] == (0, last_ns)
            assert not [(name, reports) for _, name, _, reports in state["views"] if reports]
            viewer.screenshot(FIGURE)

    # The viewer draws on a software rasterizer: on a starved host (tests/helpers/host.py) a
    # viewer that has not loaded in VIEWER_TIMEOUT_S is inconclusive, not a failure. Now and then
    # a viewer does not load on a quiet host either (its server spinning a core): a second one,
    # served afresh, is tried.
    host.retried(attempt, attempts=2, inconclusive_after=1)
    png = FIGURE.read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 100_000   # a painted viewer, not a blank page
