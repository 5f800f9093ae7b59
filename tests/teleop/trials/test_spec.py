"""Trial files: the conditions (a product and a list), profiles as `teleop netem set` takes them,
courses beside the file, the operator and its clock, the participants' indices; a bad trial file
exits 2 in one line naming the condition (or table) and the key, before anything is run or written."""

from pathlib import Path

import pytest

from teleop.apps.cli import main
from teleop.trials import spec

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"
GOOD = {
    "trial": 'operator = "script"\nclock = "lockstep"\nduration_s = 1\ncase = "s2"\nparticipants = ["P01", "P02"]',
    "profiles": 'near = "constant:0.05"\nsplit = {d1 = "constant:0.1", d2 = "constant:0.2"}\n'
                f'lossy = "{ROOT / "scenarios" / "profiles" / "bad_link.toml"}"',
    "courses": 'b = "test_b.toml"',
    "product": 'profile = ["near", "split"]\nscheme = ["A", "B"]\ncourse = ["b"]',
}


def write(tmp_path: Path, tables: dict, extra: str = "") -> Path:
    """A trial file in tmp_path (beside a copy of Test B) of `tables` (name -> body; None leaves one out)."""
    (tmp_path / "test_b.toml").write_text(f'extends = "{ROOT / "scenarios" / "paper.toml"}"\nname = "test_b"\n'
                                         '[control]\nscheme = "B"\n')
    path = tmp_path / "trial.toml"
    path.write_text("".join(f"[{name}]\n{body}\n" for name, body in tables.items() if body is not None) + extra)
    return path


def test_conditions_are_the_product_then_the_list(tmp_path):
    trial = spec.load(write(tmp_path, GOOD, '[[condition]]\nprofile = "lossy"\nscheme = "pd"\ncourse = "b"\n'
                                           'name = "lossy-pd"\n'))
    assert [c.name for c in trial.conditions] == ["b-A-near", "b-B-near", "b-A-split", "b-B-split", "lossy-pd"]
    assert (trial.operator, trial.live, trial.clock, trial.count) == ("script", False, "lockstep", 2)
    split, lossy = trial.conditions[2], trial.conditions[4]
    assert split.links == (("d1", "constant:0.1"), ("d2", "constant:0.2"))
    assert dict(lossy.links)["d1"] == "sine:mean=0.3,amp=0.1,period=4;loss=ge:p=0.01,r=0.3;dropout=40.0:0.6;dropout=70.0:0.1"
    assert split.spec.scenario.delay.d2 == "constant:0.2" and split.spec.scheme == "A" and split.spec.case == "s2"
    assert split.spec.duration_s == 1.0 and split.spec.scenario.operator.source == "script"
    assert split.course_file == (tmp_path / "test_b.toml").resolve()


def test_participants_index_by_position_or_by_index(tmp_path):
    trial = spec.load(write(tmp_path, GOOD))
    assert trial.index_of("P02", None) == 1 and trial.index_of("P02", 1) == 1
    assert [c.name for c in trial.order(1)] == [trial.conditions[k].name for k in (1, 2, 0, 3)]
    with pytest.raises(spec.TrialError, match="P03: not in .trial. participants"):
        trial.index_of("P03", None)
    with pytest.raises(spec.TrialError, match="P02 is participant 1"):
        trial.index_of("P02", 0)
    with pytest.raises(spec.TrialError, match="a directory name"):
        trial.index_of("../P01", None)
    counted = spec.load(write(tmp_path, {**GOOD, "trial": GOOD["trial"].replace('["P01", "P02"]', "8")}))
    assert counted.index_of("anyone", 7) == 7 and counted.count == 8
    with pytest.raises(spec.TrialError, match="give the participant's --index"):
        counted.index_of("anyone", None)
    with pytest.raises(spec.TrialError, match=r"--index 8: not in 0..7"):
        counted.index_of("anyone", 8)


def test_a_replay_is_found_beside_the_trial_file(tmp_path):
    head = GOOD["trial"].replace('"script"', '"replay:drive"')
    with pytest.raises(spec.TrialError, match=r"\[trial\] operator: replay:.*drive: no operator stream there"):
        spec.load(write(tmp_path, {**GOOD, "trial": head}))


BAD = [
    ({"product": GOOD["product"].replace('"B"', '"X"')}, "condition 'b-X-near': scheme 'X': unknown scheme 'X'"),
    ({"profiles": GOOD["profiles"].replace("constant:0.05", "wobble:3")}, "condition 'b-A-near': profile 'near':"),
    ({"profiles": GOOD["profiles"].replace("constant:0.05", "constant:5"),
      "trial": GOOD["trial"] + "\nset = {\"delay.strict\" = true}"},
     "condition 'b-A-near': profile 'near': d1: delay 5 s at t = 0 s exceeds the bound T1 = 0.8 s"),
    ({"profiles": GOOD["profiles"].replace("bad_link.toml", "nope.toml")},   # an entry no condition uses
     "[profiles] lossy: " + str(ROOT / "scenarios" / "profiles" / "nope.toml") + ": no such profile file"),
    ({"profiles": GOOD["profiles"].replace("bad_link.toml", "nope.toml"),
      "product": GOOD["product"].replace('"split"]', '"lossy"]')},
     ("condition 'b-A-lossy': profile 'lossy': ", "nope.toml: no such profile file")),
    ({"courses": 'b = "nope.toml"'}, "condition 'b-A-near': course 'b': nope.toml: no such file"),
    ({"product": GOOD["product"].replace('["near", "split"]', '["near", "far"]')},
     "condition 'b-A-far': profile 'far': not in [profiles] (near, split, lossy)"),
    ({"trial": GOOD["trial"] + "\ndurations = 3"}, "unknown key [trial] durations"),
    ({"trial": GOOD["trial"] + "\nset = {\"link.nope\" = 1}"}, "condition 'b-A-near': [trial.set]: --set 'link.nope=1': "
                                                              "unknown key 'nope' in [link]"),
    ({"trial": GOOD["trial"].replace('case = "s2"', 'case = "s9"')}, ("condition 'b-A-near': case 's9': ", "unknown case 's9'")),
    ({"trial": GOOD["trial"].replace('"script"', '"console"')},
     "[trial] clock = 'lockstep': the operator 'console' is a person"),
    ({"trial": GOOD["trial"].replace('"script"', '"wand"')}, "[trial] operator: unknown operator source 'wand'"),
    ({"product": GOOD["product"] + "\nseed = [1]"}, "unknown key [product] seed"),
    ({"trial": GOOD["trial"] + '\nmetrics = ["collisions"]'}, "[trial] metrics: unknown column 'collisions'"),
    ({"trial": GOOD["trial"].replace('["P01", "P02"]', '["P01", "P01"]')}, "[trial] participants must be"),
    ({"product": None}, "no conditions"),
    ({"extra": "a = 1"}, "unknown table [extra]"),
]


@pytest.mark.parametrize("change, message", BAD, ids=[str(m)[:40] for _, m in BAD])
def test_a_bad_trial_file_is_refused_before_any_run_naming_where(tmp_path, capsys, change, message):
    path = write(tmp_path, {**GOOD, **change})
    out = tmp_path / "out"
    assert main(["trial", str(path), "--participant", "P01", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    parts = message if isinstance(message, tuple) else (message,)
    assert all(part in err for part in parts) and err.count("\n") == 1 and str(path) in err, err
    assert not out.exists()


def test_a_bad_listed_condition_is_named_by_its_place(tmp_path, capsys):
    extra = '[[condition]]\nprofile = "near"\nscheme = "pd"\ncourse = "b"\n[[condition]]\nprofile = "near"\nshceme = "A"\n'
    assert main(["trial", str(write(tmp_path, GOOD, extra)), "--participant", "P01", "--out", str(tmp_path / "o")]) == 2
    assert "[[condition]] 2: unknown key shceme" in capsys.readouterr().err
    extra = '[[condition]]\nprofile = "near"\nscheme = "A"\ncourse = "b"\nname = "again"\n'
    with pytest.raises(spec.TrialError, match="condition 'again' repeats condition 'b-A-near' .\\[product\\]."):
        spec.load(write(tmp_path, GOOD, extra))
