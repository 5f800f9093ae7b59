"""Rerun recordings of a run: the one package that speaks Rerun (the control code never imports it).

Every process of a run logs into ONE recording: application id `teleop`, recording id = the run
id. The leader, the follower and the proxy each open their own stream (`python -m leader_site`,
`follower_site`, `netem`), `teleop launch` merges their files, `teleop simulate` logs the whole
run from its trajectory after the run, through the same code (`SiteLog.columns`, one block
of named columns).

Sinks: `--rerun save|connect [URL]|spawn|off`, the same flag in every program (`sink.py`).

Timelines: `sim_time` (duration, the tick time t_j = j·period, exact in ns) on everything;
`wall_time` (timestamp) on a site's rows and events where it differs: the wall clock at which the
site committed each row (the end of its tick). The proxy's messages are on `sim_time` only
(their wall clocks are the proxy's log's, `messages.parquet`; their achieved delay is a series).

Entities. A site's row columns (trajectory.columns(scheme, site)) are one entity, /<site>/series,
in row order, then the derived series of the paper's comparison (entities.py: one entity per plot
cost every row a row id and timestamps per entity, a third of the file). A row is one struct
(entities.COMPONENT) with a float64 field per series (entities.Series: its field, its name
"q_m 1", "u_s ω", ..., its column); `series_of` says which series hold a column. Each of the
blueprint's plots has one line per series it shows, reading that field, so its legend lists
exactly those (a column that no plot names, a scheme's own signal, is plotted under "other
columns"). The proxy's and `teleop simulate`'s per-message delays are struct entities likewise.

| path                                   | what                                                     |
|----------------------------------------|----------------------------------------------------------|
| /leader/series                         | the leader's row: q_m, q̇_m, τ_m and its parts τ_K, τ_nn, τ_δ, τ_damp, τ_h, e_m, r_m, ‖Ŵ_m‖, the channel, d1, age1, link1 (code), used1, due1, E_obs1; then k_g q_m (the coordination plot draws it against used1's z_s, the z_s(t − d1) the controller used) |
| /follower/series                       | the follower's row: pose, v_s, v_y, z_s, u_s and its parts, f_e, e_s, r_s, ż_s, μ_c, μ_v, ‖Ŵ_s‖, the channel, the contact (f_ey, F_n, n_c), d2, age2, link2, used2, due2, E_obs2; then k_g q_m(t − d2) as the controller used it (used2; else e_s + z_s, (9)) |
| /leader/operator                       | a live source's operator stream (teleop/operator/stream.py), a row per tick: input time, axes 0-3, buttons (bit i: button i), enable, engaged, q_d, input latency |
| /<site>/link_state                     | the link monitor's state (StateChange, at each change)   |
| /<site>/events                         | text log: link transitions, the end of the run           |
| /leader/arm/links                      | the 2-DOF arm in 3D (links and joints), 20 Hz            |
| /follower/top/robot, /follower/top/trail | top view: body with a nose (the heading) and the lateral-slip arrow; its trail; 20 Hz (2D views draw y down: y and φ are logged negated) |
| /follower/top/course/{line,gates,goal,circles,walls} | the scenario's course ([task]), static: centre line, gates (or waypoints), goal, obstacles |
| /follower/top/contacts                 | where the robot's disc touches an obstacle (p + R n_c), at the drawings' rate while F_n > 0; "contact begins"/"ends" lines in /follower/events |
| /link/d1|d2/delay                      | `teleop simulate`: imposed and achieved delay of each message received (teleop/results/realised.py) |
| /netem/d1|d2/messages                  | per message: imposed delay, drops so far; in real time the achieved delay (NaN if not forwarded) |
| /netem/events                          | profile changes                                          |

Per-weight values of Ŵ_m, Ŵ_s are not in the rows (only their norms W_m_norm, W_s_norm), so only
the norms are logged.

Cost: the sites hand over their rows in blocks (the row recorder's FLUSH_ROWS) and a block goes
out as a few `send_columns` chunks (its rows, the link state's changes, the drawing), one chunk per
tick (`SiteLog.step`), so no tick waits for a whole block: a chunk costs ~0.1-0.2 ms whatever its
length, but the rows' (a struct of ~70 fields: ~0.4 ms to build, as much to send, on a loaded
host; built in one tick, sent in the next). `make bench` prints what
this adds to a site's per-tick CPU time. Nothing here may raise into a control loop: a failure
warns once and turns the recording off. The SDK's batcher writes to the file every 200 ms, so a
killed process's file holds all but its last moments (readable, without footer); close() (in the
sites' `finally`, so also on SIGTERM) writes the footer.
"""

from teleop.recording.blueprint import make_blueprint
from teleop.recording.netemlog import NetemLog
from teleop.recording.runs import merge, record_run, record_simulation, rerun_cli
from teleop.recording.sink import (
                                   APP_ID,
                                   DEFAULT_URL,
                                   FILE_NAME,
                                   MODES,
                                   RerunSink,
                                   add_rerun_args,
                                   for_children,
                                   has_display,
                                   resolve,
                                   viewer_listening,
)
from teleop.recording.sitelog import Geometry, SiteLog
from teleop.recording.stream import Recording, open_recording

__all__ = ["APP_ID", "DEFAULT_URL", "FILE_NAME", "MODES", "Geometry", "NetemLog", "Recording", "RerunSink", "SiteLog",
           "add_rerun_args", "for_children", "has_display", "make_blueprint", "merge", "open_recording",
           "record_run", "record_simulation", "rerun_cli", "resolve", "viewer_listening"]
