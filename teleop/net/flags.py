"""The flags every process of a run takes (the two sites and the netem proxy): the same names, the
same meaning and the same help in each, so one launch line serves them all. A program adds its
own flags after these (a site its record level; each its Rerun sink)."""

from pathlib import Path

from teleop.net import security

CLOCKS = ("realtime", "lockstep")


def add_scheme_arg(p, help: str, **kwargs) -> None:
    """Add --scheme NAME to the argparse parser p, with --setting, its old name, as an alias
    (the same dest); kwargs as add_argument's (a repeatable flag's dest and action)."""
    p.add_argument("--scheme", "--setting", metavar="NAME", help=f"{help} (--setting: its old name)", **kwargs)


def add_run_args(p, whose: str) -> None:
    """Add the run's flags to the argparse parser p; `whose` names the process's certificate in
    the help of --secure ("this site's", "the netem")."""
    p.add_argument("--scenario", type=Path, required=True, help="the scenario file (TOML)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one scenario value (repeatable)")
    p.add_argument("--case", help="the scenario's case to run; default: the scenario's")
    add_scheme_arg(p, "control scheme (teleop schemes); default: the scenario's")
    p.add_argument("--seed", type=int, help="the run's seed; default: the scenario's")
    p.add_argument("--duration", type=float, metavar="S", help="run time [s]; default: the scenario's")
    p.add_argument("--run-id", required=True, help="the run's name: every process of one run takes the same")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable; the proxy, the hub, connects to none)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime: paced by the wall clock; lockstep: virtual time, equal to the in-process run")
    p.add_argument("--out", type=Path, required=True, help="the directory the process writes its outputs to")
    security.add_security_args(p, whose)
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or ulimit -r >= N)")
