"""Measured delay traces as they come: separators, columns by name or index, units, scale,
offset, loop; malformed files named by file:line:column."""

import numpy as np
import pytest

from netem.profiles import ProfileError, parse

LOG = {"comma": "seq,time_ms,owd_ms,host\n0,1000,20,a1\n1,1050,40,b2\n2,1100,30,c3\n",
       "tab": "seq\ttime_ms\towd_ms\thost\n0\t1000\t20\ta1\n1\t1050\t40\tb2\n2\t1100\t30\tc3\n",
       "spaces": "seq   time_ms  owd_ms   host\n0     1000     20       a1\n1  1050  40  b2\n2 1100 30    c3\n"}


@pytest.mark.parametrize("style", sorted(LOG))
@pytest.mark.parametrize("cols", ["time=time_ms,delay=owd_ms", "time=1,delay=2"])
def test_per_sample_logs_load_to_the_right_values(tmp_path, style, cols):
    f = tmp_path / f"{style}.log"
    f.write_text(LOG[style])
    p = parse(f"trace:{f},{cols},unit=ms,scale=0.5", "d1", 10.0)
    assert p.knots_t.tolist() == pytest.approx([0.0, 0.05, 0.1])
    assert p.knots_d.tolist() == pytest.approx([0.010, 0.020, 0.015])
    assert p.at(0.025) == pytest.approx(0.015)


def test_units_offset_loop_and_second_column(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text("t_us,a_ms,b_ms\n0,10,20\n100000,30,40\n200000,10,20\n")
    p1 = parse(f"trace:{f},time=t_us,delay=a_ms,d2=b_ms,unit=ms,time_unit=us", "d1", 1.0)
    p2 = parse(f"trace:{f},time=t_us,delay=a_ms,d2=b_ms,unit=ms,time_unit=us", "d2", 1.0)
    assert p1.at(0.1) == pytest.approx(0.03) and p2.at(0.1) == pytest.approx(0.04)
    off = parse(f"trace:{f},time=0,delay=1,unit=ms,time_unit=us,offset=0.05", "d1", 1.0)
    assert off.at(0.0) == pytest.approx(0.02) and off.at(0.05) == pytest.approx(0.03)
    loop = parse(f"trace:{f},time=0,delay=1,unit=ms,time_unit=us,loop=true", "d1", 1.0)
    assert loop.at(0.4) == pytest.approx(loop.at(0.1)) and loop.knots_t[-1] >= 1.0


@pytest.mark.parametrize("text, spec, message", [
    ("t,d\n0,0.1\n1,abc\n", "", r"x.csv:3:3: column 'd': not a number: 'abc'"),
    ("t,d\n0,0.1\n2,0.2\n1,0.3\n", "", r"x.csv:4:1: time 1 does not increase"),
    ("t,d\n0,0.1\n1\n", "", r"x.csv:3:2: no column 1 \('d'\)"),
    ("t,d\n0,0.1\n", ",delay=owd", r"x.csv:1: delay column 'owd' is not in the header"),
    ("t,d\n0,0.1\n", ",delay=7", r"x.csv:1: delay column '7'"),
    ("t,d\n0,0.1\n", ",unit=min", "unit must be s, ms or us"),
    ("t,d\n0,0.1\n", ",colour=red", "unknown trace option 'colour=red'"),
])
def test_malformed_traces_name_file_line_column(tmp_path, text, spec, message):
    f = tmp_path / "x.csv"
    f.write_text(text)
    with pytest.raises(ProfileError, match=message):
        parse(f"trace:{f}{spec}", "d1", 10.0)


def test_a_fast_trace_reports_where_it_breaks_assumption3(tmp_path):
    f = tmp_path / "jumps.csv"
    f.write_text("t_s,d_ms\n0,10\n1,10\n1.01,40\n2,40\n3,500\n")
    p = parse(f"trace:{f},unit=s,delay=d_ms,scale=0.001", "d1", 4.0)
    a3 = p.assumption3(0.4, 0.9, 4.0)
    assert not a3["holds"]
    assert a3["first_violation_t_s"] == pytest.approx(1.0)       # the 3 s/s jump at t = 1 s
    assert a3["max_rate"] == pytest.approx(3.0) and a3["max_delay_s"] == pytest.approx(0.5)
    with pytest.raises(ProfileError, match="exceeds"):
        p.validate("d1", 0.4, 0.9, 4.0)
    ok = parse(f"trace:{f},delay=d_ms,scale=0.001", "d1", 0.5).assumption3(0.4, 0.9, 0.5)
    assert ok == {"holds": True, "max_delay_s": pytest.approx(0.01), "max_rate": 0.0, "first_violation_t_s": None}
    assert np.isfinite(p.at(10.0))
