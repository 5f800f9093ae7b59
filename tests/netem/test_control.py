"""The control plane's client: finding the run, the requests, profile files, the answer's lines."""

from pathlib import Path

import pytest

from netem import control
from teleop.config.scenario import ScenarioError
from teleop.errors import UserError
from teleop.net.linkfile import write_link

PROFILES = Path(__file__).resolve().parents[2] / "scenarios" / "profiles"


def test_profile_files_become_inline_specs_and_inline_specs_pass_as_they_are():
    assert control.link_profile(str(PROFILES / "bad_link.toml")) == (
        "sine:mean=0.3,amp=0.1,period=4;loss=ge:p=0.01,r=0.3;dropout=40.0:0.6;dropout=70.0:0.1")
    assert control.link_profile("constant:0.2;loss=bernoulli:p=0.05") == "constant:0.2;loss=bernoulli:p=0.05"
    assert control.set_request("d2", "constant:0.2") == {"op": "set", "direction": "d2", "profile": "constant:0.2"}
    assert control.get_request() == {"op": "get"}


@pytest.mark.parametrize("text, named", [
    ('delay = "constant:0.1"\njitter = 3\n', "unknown key 'jitter'"),
    ("delay = 0.1\n", "delay must be a string"),
    ("dropouts = [[1.0]]\n", "dropouts[0] must be [start_s, duration_s]"),
    ("dropouts = [[true, 1.0]]\n", "dropouts[0] must be [start_s, duration_s]"),
    ('about = "nothing"\n', "sets nothing"),
])
def test_a_bad_profile_file_is_named_with_what_is_wrong(tmp_path, text, named):
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        control.link_profile(str(path))
    assert str(path) in str(exc.value) and named in str(exc.value)


def test_a_launch_directory_gives_what_the_options_leave_open(tmp_path):
    (tmp_path / "certs").mkdir()
    write_link(tmp_path, "run-7", "tls/127.0.0.1:40001", "certs")
    t = control.find_run(tmp_path, None, [], None, False)
    assert (t.keys.run_id, t.endpoints, t.secure, t.insecure) == ("run-7", ["tls/127.0.0.1:40001"],
                                                                  (tmp_path / "certs").resolve(), False)
    t = control.find_run(tmp_path, "other", ["tcp/10.0.0.1:7447"], None, True)   # the options win
    assert (t.keys.run_id, t.endpoints, t.secure, t.insecure) == ("other", ["tcp/10.0.0.1:7447"], None, True)
    write_link(tmp_path, "run-8", "tcp/127.0.0.1:40002", None)   # an --insecure launch
    t = control.find_run(tmp_path, None, [], None, False)
    assert (t.keys.run_id, t.secure, t.insecure) == ("run-8", None, True)


def test_a_run_without_an_id_or_credentials_is_refused_before_connecting():
    with pytest.raises(ScenarioError, match="which run"):
        control.find_run(None, None, [], None, False)
    with pytest.raises(UserError, match="run id"):
        control.find_run(None, "a/b", [], None, False)
    t = control.find_run(None, "x", [], None, False)
    assert t.endpoints == ["tcp/127.0.0.1:7447"]
    with pytest.raises(ScenarioError, match="no credentials"):
        control.ask(t, "operator", control.get_request())
    with pytest.raises(ScenarioError, match="needs a PROFILE"):
        control.set_request("both", "")


def test_the_answer_is_a_line_per_direction():
    d = {"profile": "constant:0.2", "epoch": 1, "bound_s": 0.4, "sent": 10, "delivered": 9, "dropped": 1}
    reply = {"ok": True, "directions": {"d1": {**d, "impairments": ""},
                                        "d2": {**d, "impairments": "jitter=normal:sigma=0.01"}}}
    assert control.direction_lines(reply) == [
        "d1: constant:0.2 (epoch 1, bound 0.4 s; sent 10, delivered 9, dropped 1)",
        "d2: constant:0.2; jitter=normal:sigma=0.01 (epoch 1, bound 0.4 s; sent 10, delivered 9, dropped 1)"]
