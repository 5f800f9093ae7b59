"""The trial file of the tests of a person's trial (docs/trials.md): two conditions of 3 s on test_b
(schemes A and B), the console as the operator, one participant, P1."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONSOLE = f"""[trial]
operator = "console"
duration_s = 3
case = "s0"
participants = ["P1"]
show = ["course", "duration_s"]
[trial.set]
"operator.timeout_s" = 0.3
[profiles]
near = "constant:0.05"
[courses]
b = "{ROOT / "scenarios" / "test_b.toml"}"
[product]
profile = ["near"]
scheme = ["A", "B"]
course = ["b"]
"""
