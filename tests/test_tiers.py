"""The tiers' lists name tests that exist: a renamed or moved test cannot slip into the fast tier
(`make check`) by matching nothing."""

from pathlib import Path

import tiers

ROOT = Path(__file__).resolve().parents[1]


def test_every_name_of_the_tiers_is_a_test():
    for name in tiers.REALTIME + tiers.SLOW:
        path, _, test = name.partition("::")
        source = (ROOT / path).read_text()
        assert not test or f"def {test}(" in source, name


def test_a_name_matches_its_file_its_test_and_the_tests_parameter_sets_only():
    names = ("tests/a.py", "tests/b.py::test_x")
    assert tiers.named("tests/a.py::test_anything[p1]", names)
    assert tiers.named("tests/b.py::test_x[s0-A]", names) and tiers.named("tests/b.py::test_x", names)
    assert not tiers.named("tests/b.py::test_xy", names) and not tiers.named("tests/c.py::test_x", names)
