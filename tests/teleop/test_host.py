"""Host facts: whether other work keeps the CPUs busy, from the pressure stall information or the load."""

import pytest

from teleop import host


@pytest.mark.parametrize("text, busy", [("some avg10=37.83 avg60=18.31 avg300=16.73 total=215054047\n"
                                         "full avg10=0.00 avg60=0.00 avg300=0.00 total=0\n", True),
                                        ("some avg10=1.50 avg60=0.20 avg300=0.05 total=12\n", False)])
def test_the_cpus_are_busy_when_tasks_wait_for_them(tmp_path, text, busy):
    (tmp_path / "cpu").write_text(text)
    assert host.cpus_busy(tmp_path / "cpu") is busy


def test_without_pressure_information_the_load_average_says(tmp_path, monkeypatch):
    monkeypatch.setattr(host, "usable_cpus", lambda: 2.0)
    for load, busy in ((0.4, False), (1.6, True)):
        monkeypatch.setattr(host.os, "getloadavg", lambda load=load: (load, load, load))
        assert host.cpus_busy(tmp_path / "absent") is busy
