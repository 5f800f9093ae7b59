"""The options the `teleop` commands share, and what they make of a run: the scenario, the run's
case, scheme, duration and seed, the output directory, the link's flags (--netem, --strict,
--dropout, --loss) and the operator's (--operator) as scenario overrides, and the checks made
before any work (the operator source, the memory a run needs, a viewer to connect to)."""

import argparse
import json
from pathlib import Path

from teleop import host
from teleop.config.scenario import ScenarioError
from teleop.net.flags import add_scheme_arg


def scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", type=Path, help="scenario TOML file, e.g. scenarios/test_b.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a scenario value (repeatable)")


def run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", help="delay case (s0, s1, ...); default: the scenario's")
    add_scheme_arg(p, "control scheme (A, B, pd, ...: `teleop schemes`); default: the scenario's [control] scheme")
    p.add_argument("--duration", type=float, help="simulated seconds; default: the scenario's")
    p.add_argument("--seed", type=int, help="seed of the networks' input weights V and of the link's loss draws; "
                                            "default: the scenario's [run] seed (a sweep also draws the initial "
                                            "conditions from its seeds)")


def out_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output directory (created whole or not at all)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dropout", action="append", default=[], metavar="d1|d2|both:START_S:DURATION_S",
                   help="lose every message sent in [START, START + DURATION) (repeatable; adds to [link] dropouts)")
    p.add_argument("--loss", action="append", default=[], metavar="d1|d2|both:MODEL",
                   help="loss model of a direction: bernoulli:p=0.05 or ge:p=0.01,r=0.3 (sets [link] loss_d1/loss_d2)")
    p.add_argument("--netem", metavar="LINK",
                   help="link string for both directions: a delay profile and ;-separated suffixes, e.g. "
                        "'constant:0.05;jitter=normal:sigma=0.01;duplicate=0.01' (sets delay.d1 and delay.d2)")
    p.add_argument("--strict", action="store_true",
                   help="refuse a profile that breaks Assumption 3 (delay.strict = true); default: run it and report")


def operator_args(p: argparse.ArgumentParser, simulate: bool) -> None:
    kinds = "script, course or replay:RUN_DIR" if simulate else "script, course, replay:RUN_DIR or a live source"
    p.add_argument("--operator", metavar="SOURCE",
                   help=f"where tau_h comes from: {kinds} (`teleop operators`; sets [operator] source)")


def with_operator(args, overrides: list[str]) -> list[str]:
    """The overrides plus --operator's source (a replay's directory made absolute: the site
    processes resolve it too)."""
    if not args.operator:
        return list(overrides)
    source = args.operator
    kind, colon, arg = source.partition(":")
    if kind == "replay" and arg:
        source = f"replay:{Path(arg).resolve()}"
    return [*overrides, f"operator.source={json.dumps(source)}"]


def check_operator(args, sc, simulate: bool) -> None:
    """The run's operator source exists, with its argument (and, for a replay, its stream); a
    live one only where a person can drive: a real-time launch; a launch's --console-bind only for
    the console, and off loopback only secured."""
    from teleop.operator import console, sources, stream

    where = "--operator" if args.operator else f"{sc.source}: [operator] source"
    kind, arg = sources.kind_of(sc.operator.source, where)
    if kind.name == "replay":
        stream.find(arg)
    if kind.live and simulate:
        raise ScenarioError(f"{where} {sc.operator.source}: teleop simulate takes script, course or replay:RUN_DIR; "
                            "a person drives a real-time launch")
    if kind.live and args.clock != "realtime":
        raise ScenarioError(f"{where} {sc.operator.source}: a live source needs --clock realtime")
    if not simulate:
        console.check_bind(args.console_bind, sc.operator.source, secured=not args.insecure)


def with_link(args, overrides: list[str]) -> list[str]:
    """The overrides plus what --netem, --strict, --dropout and --loss say, in the scenario's terms
    (the site processes get the same list, so every process sees the same link)."""
    from netem.loss import parse_dropout, parse_loss
    from teleop.config import scenario

    out = list(overrides)
    if args.netem:
        out += [f"delay.d1={args.netem}", f"delay.d2={args.netem}"]
    if args.strict:
        out.append("delay.strict=true")
    for item in args.loss:
        which, sep, model = item.partition(":")
        if not sep or which not in ("d1", "d2", "both"):
            raise ScenarioError(f"--loss {item!r}: expected d1|d2|both:MODEL, e.g. d2:bernoulli:p=0.05")
        parse_loss(model)
        for d in (("d1", "d2") if which == "both" else (which,)):
            out.append(f'link.loss_{d}="{model}"')
    if args.dropout:
        drops = [list(d) for d in scenario.load(args.scenario, out).link.dropouts]
        for item in args.dropout:
            which, sep, rest = item.partition(":")
            if not sep or which not in ("d1", "d2", "both"):
                raise ScenarioError(f"--dropout {item!r}: expected d1|d2|both:START_S:DURATION_S, e.g. d2:5:0.6")
            start, duration = parse_dropout(rest, f"--dropout {item}")
            drops.append([which, start, duration])
        out.append("link.dropouts=[" + ", ".join(f'["{w}", {s!r}, {d!r}]' for w, s, d in drops) + "]")
    return out


def check_memory(rs) -> None:
    """Refuse up front a run whose trajectory cannot fit in memory (naming what it would need)."""
    from teleop.kernels.body import BODY_WIDTH
    from teleop.results import trajectory

    # Per tick: both sites' rows and the assembled copy, the message bodies and releases, t.
    rows = trajectory.width(rs.laws, "leader") + trajectory.width(rs.laws, "follower")
    need = rs.n_ticks * (2 * 8 * rows + 2 * 8 * BODY_WIDTH + 2 * 8 + 8)
    available = host.available_memory()
    if need > available:
        raise ScenarioError(f"--duration {rs.duration_s:g} s: {rs.n_ticks} ticks would need about {size(need)} of "
                            f"memory; {size(available)} is available")


def size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}"
        n /= 1024


def check_viewer(rerun) -> None:
    """--rerun connect URL with nothing listening there: refused before any work."""
    from teleop import recording

    if rerun.mode == "connect" and not recording.viewer_listening(rerun.url):
        raise ScenarioError(f"--rerun connect {rerun.url}: no viewer listening there (start one with `rerun`, "
                            "or record with --rerun save)")
