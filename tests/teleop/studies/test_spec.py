"""Study files: axes as lists, ranges and seeded samples; every run resolved before any starts; bad
input exits 2 naming the axis and the value, before anything is written or run."""

from pathlib import Path

import pytest

from teleop.apps.cli import main
from teleop.studies import spec, sweep

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"


def _study(tmp_path: Path, axes: str, head: str = "") -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'[study]\nscenario = "{TEST_B}"\nduration_s = 1\nmetrics = ["rms_e_w"]\n{head}\n[axes]\n{axes}\n')
    return path


def test_ranges_and_samples(tmp_path):
    st = spec.load(_study(tmp_path, 'delay_bound = {from = 0.0, to = 1.5, num = 16}\n'
                                    'seed = {from = 1, to = 5, step = 2}\n'
                                    '"link.loss_d2" = ["none", "bernoulli:p=0.1"]\n'
                                    '"supervision.stop_after_s" = {random = "uniform", low = 0.2, high = 0.4, n = 3, seed = 7}\n'))
    T, seeds, loss, stop = (a.values for a in st.axes)
    assert len(T) == 16 and T[0] == 0.0 and T[-1] == 1.5 and T[1] == pytest.approx(0.1)
    assert seeds == (1, 3, 5) and all(type(s) is int for s in seeds)
    assert loss == ("none", "bernoulli:p=0.1")
    assert len(stop) == 3 and all(0.2 <= v < 0.4 for v in stop)
    assert spec.load(tmp_path / "s.toml").axes[3].values == stop   # the sample is its seed's
    log = spec.load(_study(tmp_path, 'dropout_s = {from = 0.01, to = 2.0, num = 12, log = true}',
                           'dropout = {direction = "d2", start_s = 1.0}')).axes[0].values
    assert log[0] == pytest.approx(0.01) and log[-1] == pytest.approx(2.0)
    assert log[1] / log[0] == pytest.approx(log[-1] / log[-2])


def test_runs_resolve_in_product_order_with_their_overrides(tmp_path):
    st = spec.load(_study(tmp_path, 'delay_bound = [0.0, 0.5]\nscheme = ["A", "pd"]\n"link.loss_d2" = ["none", "bernoulli:p=0.1"]\n'
                                    'dropout_s = [0.3]', 'dropout = {direction = "both", start_s = 0.5}'))
    runs = spec.resolve(st)
    assert [r.index for r in runs] == list(range(8))
    last = runs[-1]
    assert dict(last.point) == {"delay_bound": 0.5, "scheme": "pd", "link.loss_d2": "bernoulli:p=0.1", "dropout_s": 0.3}
    rs = last.spec
    assert rs.bounds == (0.5, 0.5) and rs.scheme == "pd" and rs.duration_s == 1.0
    assert rs.scenario.link.loss_d2 == "bernoulli:p=0.1"
    assert rs.scenario.link.dropouts[-1] == ("both", 0.5, 0.3)
    assert len({r.run_id for r in runs}) == 8
    assert spec.resolve(st)[3].run_id == runs[3].run_id   # the id is the resolved run's, stable


def test_the_old_axis_name_setting_is_the_scheme_axis(tmp_path):
    old = spec.load(_study(tmp_path, 'setting = ["A", "pd"]'))
    new = spec.load(_study(tmp_path, 'scheme = ["A", "pd"]'))
    assert old.axes == new.axes == (spec.Axis("scheme", ("A", "pd")),)
    assert old.describe() == new.describe()
    assert [r.run_id for r in spec.resolve(old)] == [r.run_id for r in spec.resolve(new)]


def test_sweep_is_the_shipped_test_c_study():
    """`teleop sweep scenarios/test_c.toml` and scenarios/studies/test_c.toml are the same runs."""
    shipped = spec.resolve(spec.load(ROOT / "scenarios" / "studies" / "test_c.toml"))
    built = spec.resolve(sweep.study(ROOT / "scenarios" / "test_c.toml", [], None, None))
    assert [r.run_id for r in shipped] == [r.run_id for r in built] and len(shipped) == 7 * 3 * 5
    assert all(r.spec.perturb_initial for r in shipped)


def test_shipped_studies_resolve():
    sizes = {p.stem: len(spec.resolve(spec.load(p))) for p in (ROOT / "scenarios" / "studies").glob("*.toml")}
    assert sizes == {"delay_bound": 16 * 3 * 3, "dropout": 12 * 3 * 3, "test_c": 105}


@pytest.mark.parametrize("axes, head, message", [
    ('"link.nope" = [1]', "", "axis 'link.nope' = 1: --set 'link.nope=1': unknown key 'nope' in [link]"),
    ('"nosuch.x" = [1]', "", "axis 'nosuch.x' = 1: --set 'nosuch.x=1': unknown table 'nosuch'"),
    ("wobble = [1]", "", "axis 'wobble': unknown axis"),
    ("case = []", "", "axis 'case': the axis is empty"),
    ("seed = {from = 3, to = 1, step = 1}", "", "axis 'seed': a stepped range needs step > 0, to ≥ from"),
    ('case = ["s1", "s9"]', "", "axis 'case' = 's9': "),
    ('scheme = ["A", "C"]', "", "axis 'scheme' = 'C': unknown scheme 'C'"),
    ('setting = ["A"]\nscheme = ["B"]', "", "axes 'setting' and 'scheme' are one axis ('setting' is its old name)"),
    ('"follower.m" = [31.0, "heavy"]', "", "axis 'follower.m' = 'heavy': "),
    ('"delay.d2" = ["constant:0.2", "constant:-0.5"]', "", "axis 'delay.d2' = 'constant:-0.5': "),
    ('"link.loss_d1" = ["bernoulli:p=2"]', "", "axis 'link.loss_d1' = 'bernoulli:p=2': "),
    ('delay_bound = [0.1, -0.2]', "", "axis 'delay_bound' = -0.2: a delay bound must be ≥ 0"),
    ("dropout_s = [0.1]", "", "axis 'dropout_s' needs [study] dropout"),
    ("seed = [1, 1]", "", "axis 'seed': value 1 appears twice"),
    ("seed = [1]", 'metrics = ["rms_nope"]', "unknown metric 'rms_nope'"),
])
def test_bad_input_exits_2_naming_axis_and_value_before_any_run(tmp_path, capsys, axes, head, message):
    path = tmp_path / "s.toml"
    body = f'scenario = "{TEST_B}"\nduration_s = 1\n' + (head or 'metrics = ["rms_e_w"]')
    path.write_text(f"[study]\n{body}\n[axes]\n{axes}\n")
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("teleop study: error: "), err
    assert message in err, err
    assert not out.exists()


def test_study_file_mistakes(tmp_path, capsys):
    for text, message in [
        ("[axes]\nseed = [1]\n", "missing table [study]"),
        (f'[study]\nscenario = "{TEST_B}"\nmetrics = ["rms_e_w"]\n', "missing table [axes]"),
        ('[study]\nscenario = "nope.toml"\nmetrics = ["rms_e_w"]\n[axes]\nseed = [1]\n', "'nope.toml': no such file"),
        (f'[study]\nscenario = "{TEST_B}"\nmetrics = ["rms_e_w"]\ncolour = 1\n[axes]\nseed = [1]\n', "unknown key [study] colour"),
        (f'[study]\nscenario = "{TEST_B}"\nmetrics = []\n[axes]\nseed = [1]\n', "metrics must be a non-empty list"),
    ]:
        path = tmp_path / "s.toml"
        path.write_text(text)
        assert main(["study", str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert main(["study", str(tmp_path / "absent.toml"), "--out", str(tmp_path / "out")]) == 2
    assert "no such study file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
