"""The `teleop` command: simulate, sweep, check, launch, netem, assemble and certs.

A user mistake (bad scenario, unknown case, invalid profile, unknown --set key, occupied output
directory) exits with status 2 and one line naming the problem; nothing is written.
"""

import argparse
import sys
import time
from pathlib import Path

from netem.profiles import ProfileError
from teleop.outputs import OutputError
from teleop.recording import add_rerun_args
from teleop.scenario import SETTINGS, ScenarioError

USER_ERRORS = (ScenarioError, ProfileError, OutputError, ValueError)


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", type=Path, help="scenario TOML file, e.g. scenarios/test_b.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a scenario value (repeatable)")


def _run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", help="delay case (s0, s1, ...); default: the scenario's")
    p.add_argument("--setting", choices=SETTINGS, help="damping setting; default: the scenario's")
    p.add_argument("--duration", type=float, help="simulated seconds; default: the scenario's")
    p.add_argument("--seed", type=int, help="seed of V and, with --perturb, the initial conditions")


def _out_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output directory (created whole or not at all)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def _link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dropout", action="append", default=[], metavar="d1|d2|both:START_S:DURATION_S",
                   help="lose every message sent in [START, START + DURATION) (repeatable; adds to [link] dropouts)")
    p.add_argument("--loss", action="append", default=[], metavar="d1|d2|both:MODEL",
                   help="loss model of a direction: bernoulli:p=0.05 or ge:p=0.01,r=0.3 (sets [link] loss_d1/loss_d2)")


def _with_link(args, overrides: list[str]) -> list[str]:
    """The overrides plus what --dropout and --loss say, in the [link] table's terms (the site
    processes get the same list, so every process sees the same link)."""
    from teleop import scenario
    from netem.loss import parse_dropout, parse_loss

    out = list(overrides)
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


def cmd_simulate(args) -> int:
    from teleop import scenario, system
    from teleop.report import write_run

    sc = scenario.load(args.scenario, _with_link(args, args.overrides))
    rs = system.spec(sc, args.case, args.setting, args.seed, args.duration)
    system.link(rs)  # validate the profiles before any work
    from teleop import runner

    t0 = time.perf_counter()
    result = runner.simulate(rs)
    elapsed = time.perf_counter() - t0
    also = None
    if args.rerun.mode != "off":
        from teleop import recording

        def also(stage):
            recording.record_simulation(args.rerun, rs, result.trajectory, result.metrics.get("events", []), stage)
    write_run(args.out, result.spec, result.trajectory, result.metrics, args.force, extra={"wall_s": elapsed},
              also=also)
    m = result.metrics
    print(f"{sc.name} {rs.case} setting {rs.setting}: {rs.duration_s:g} s simulated in {elapsed:.2f} s | "
          f"RMS ‖q̇_m‖ {m['rms_qdot_m']:.4f}  ‖ż_s‖ {m['rms_zdot_s']:.4f}  e_v {m['rms_e_v']:.4f}  "
          f"e_ω {m['rms_e_w']:.4f} -> {args.out}")
    return 0


def cmd_sweep(args) -> int:
    from teleop import scenario
    from teleop.sweep import run_sweep

    sc = scenario.load(args.scenario, args.overrides)
    run_sweep(sc, args.out, seeds=args.seeds, jobs=args.jobs, duration_s=args.duration, force=args.force)
    return 0


def cmd_check(args) -> int:
    from teleop import scenario, stability

    sc = scenario.load(args.scenario, args.overrides)
    cases = [args.case] if args.case else list(sc.cases)
    settings = [args.setting] if args.setting else list(SETTINGS)
    for case in cases:
        sc.bounds(case)
    print(stability.format_table(sc, cases, settings))
    return 0


def cmd_launch(args) -> int:
    from teleop import scenario, system
    from teleop.launch import launch

    overrides = _with_link(args, args.overrides)
    if args.netem:
        overrides += [f"delay.d1={args.netem}", f"delay.d2={args.netem}"]
    sc = scenario.load(args.scenario, overrides)
    rs = system.spec(sc, args.case, args.setting, args.seed, args.duration)
    m = launch(rs, args.scenario, overrides, args.clock, args.out, args.direct, args.force, args.run_id,
               secure=args.secure, rerun=args.rerun, rt_priority=args.rt_priority)
    line = (f"{sc.name} {rs.case} setting {rs.setting} ({args.clock}{', direct' if args.direct else ''}): "
            f"{rs.duration_s:g} s in {m['wall_s']:.1f} s | RMS ‖q̇_m‖ {m['rms_qdot_m']:.4f}  ‖ż_s‖ {m['rms_zdot_s']:.4f}  "
            f"e_v {m['rms_e_v']:.4f}  e_ω {m['rms_e_w']:.4f}")
    if m["timing"]:
        lt = {s: m["timing"][s]["tick_lateness_ms"]["p99"] for s in ("leader", "follower")}
        de = {d: m["link"][d]["delay_error_ms"]["p99"] for d in ("d1", "d2")}
        line += f" | lateness p99 {lt['leader']:.2f}/{lt['follower']:.2f} ms, delay error p99 {de['d1']:.2f}/{de['d2']:.2f} ms"
    print(line + f" -> {args.out}")
    return 0


def cmd_netem(args) -> int:
    from teleop import transport, wire

    keys = transport.keys(args.run_id)
    if args.action == "set" and not args.profile:
        raise ScenarioError("netem set needs a PROFILE: an inline spec (constant:0.2;loss=bernoulli:p=0.05) or a .toml file")
    request = {"op": "get"} if args.action == "get" else {"op": "set", "direction": args.direction,
                                                          "profile": _link_profile(args.profile)}
    tls = transport.secured(args.secure, args.identity)
    conf = transport.make_config("client", args.connect or [transport.DEFAULT_ENDPOINT], (),
                                 connect_timeout_ms=3000, tls=tls)
    with transport.Link(conf) as link:
        replies = link.query(keys.control, wire.encode_obj(request), timeout_s=3.0)
    if not replies:
        raise NetemError(f"no proxy answered for run '{args.run_id}' at {', '.join(args.connect or [transport.DEFAULT_ENDPOINT])}"
                         + (f" (a secured proxy answers the {transport.OPERATOR} identity only; this is "
                            f"'{args.identity}')" if tls and args.identity != transport.OPERATOR else ""))
    reply = wire.decode_obj(replies[0])
    if not reply.get("ok"):
        raise NetemError(f"refused: {reply.get('error')}")
    for name, d in reply["directions"].items():
        print(f"{name}: {d['profile']} (epoch {d['epoch']}, bound {d['bound_s']:g} s; sent {d['sent']}, "
              f"delivered {d['delivered']}, dropped {d['dropped']})")
    return 0


def _link_profile(profile: str) -> str:
    """PROFILE as the proxy takes it: an inline spec as it is, or a TOML profile file turned into one
    (keys delay, loss, dropouts; the proxy validates the result against its bounds)."""
    import tomllib

    path = Path(profile)
    if not profile.endswith(".toml"):
        return profile
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"profile file {path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"profile file {path}: not valid TOML ({exc})") from None
    unknown = set(data) - {"delay", "loss", "dropouts"}
    if unknown:
        raise ScenarioError(f"profile file {path}: unknown key '{sorted(unknown)[0]}' (delay, loss, dropouts)")
    parts = []
    for key in ("delay", "loss"):
        if key in data:
            if not isinstance(data[key], str):
                raise ScenarioError(f"profile file {path}: {key} must be a string, e.g. constant:0.2")
            parts.append(data[key] if key == "delay" else f"loss={data[key]}")
    for i, item in enumerate(data.get("dropouts", [])):
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item)):
            raise ScenarioError(f"profile file {path}: dropouts[{i}] must be [start_s, duration_s]")
        parts.append(f"dropout={item[0]}:{item[1]}")
    if not parts:
        raise ScenarioError(f"profile file {path}: sets nothing (delay, loss, dropouts)")
    return ";".join(parts)


class NetemError(RuntimeError):
    pass


def cmd_assemble(args) -> int:
    from teleop.launch import assemble_dir

    m, problems = assemble_dir(args.dir, args.scenario)
    print(f"{m['scenario']} {m['case']} setting {m['setting']} ({m['clock']}): {m['duration']:g} s | "
          f"RMS ‖q̇_m‖ {m['rms_qdot_m']:.4f}  ‖ż_s‖ {m['rms_zdot_s']:.4f}  e_v {m['rms_e_v']:.4f}  "
          f"e_ω {m['rms_e_w']:.4f} -> {args.dir}")
    for problem in problems:
        print(f"teleop assemble: incomplete run: {problem}", file=sys.stderr)
    return 1 if problems else 0


def cmd_certs(args) -> int:
    from teleop import certs

    written = certs.create(args.dir, args.names or certs.IDENTITIES, days=args.days, new_ca=args.new_ca,
                           extra_sans=args.san)
    for path in written:
        if not path.name.endswith("-key.pem"):
            print(certs.describe(path))
    print(f"-> {args.dir} (keys mode 0600; ca-key.pem issues certificates: keep it off the hosts that run the processes)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="teleop", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="run one scenario in-process")
    _scenario_args(p)
    _run_args(p)
    _link_args(p)
    _out_args(p)
    add_rerun_args(p, default="off")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("sweep", help="Test C: every case and setting over several seeds")
    _scenario_args(p)
    _out_args(p)
    p.add_argument("--seeds", type=int, help="initial conditions and V seeds per case; default [sweep] seeds")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--duration", type=float, help="simulated seconds per run; default: the scenario's")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("launch", help="the networked co-simulation: proxy, leader and follower processes")
    _scenario_args(p)
    _run_args(p)
    _link_args(p)
    _out_args(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--netem", metavar="PROFILE", help="inline delay profile for both directions")
    group.add_argument("--direct", action="store_true", help="no proxy: the sites talk to each other")
    p.add_argument("--run-id", help="run id (namespaces every key); default: generated")
    p.add_argument("--secure", type=Path, metavar="CERTDIR",
                   help="TLS on every link, each process with its own certificate from CERTDIR (teleop certs), "
                        "access rules in the router; default: plain tcp on loopback")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="real time: every process under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or "
                        "ulimit -r >= N); default: the normal scheduler")
    add_rerun_args(p, default="save")
    p.set_defaults(func=cmd_launch)

    p = sub.add_parser("netem", help="read or change the running proxy's delay profile")
    # get and set as sub-commands: an optional positional PROFILE after the options
    # (`set --run-id ID constant:0.2`) is not parsed by argparse otherwise.
    actions = p.add_subparsers(dest="action", required=True)
    for action in ("get", "set"):
        q = actions.add_parser(action, help="the running profiles" if action == "get" else "a new profile")
        if action == "set":
            q.add_argument("profile", help="an inline profile, e.g. constant:0.2 or \"constant:0.2;loss=bernoulli:p=0.05;dropout=30:0.6\", or a .toml profile file (scenarios/profiles/)")
            q.add_argument("--direction", choices=("d1", "d2", "both"), default="both")
        q.add_argument("--run-id", required=True)
        q.add_argument("--connect", action="append", default=[], help="the proxy's endpoint")
        q.add_argument("--secure", type=Path, metavar="CERTDIR", help="a secured proxy: TLS with a certificate from CERTDIR")
        q.add_argument("--identity", default="operator",
                       help="whose certificate to present with --secure (default operator, the only one the proxy answers)")
        q.set_defaults(func=cmd_netem)

    p = sub.add_parser("assemble", help="metrics.json and trajectory.npz of a run whose processes ran elsewhere "
                                        "(Docker Compose): from DIR/leader, DIR/follower, DIR/netem")
    p.add_argument("dir", type=Path, help="run directory; the results are written into it")
    p.add_argument("--scenario", type=Path, help="the scenario file, if not at the path the sites recorded")
    p.set_defaults(func=cmd_assemble)

    p = sub.add_parser("certs", help="a local certificate authority and a certificate per identity, for --secure")
    p.add_argument("dir", type=Path, help="certificate directory (created; an existing authority is reused)")
    p.add_argument("--names", nargs="+", help="identities to issue (default: leader follower netem operator)")
    p.add_argument("--days", type=int, default=365, help="validity [days] (default 365)")
    p.add_argument("--new-ca", action="store_true", help="replace the authority (then reissue every identity)")
    p.add_argument("--san", action="append", default=[], metavar="HOST",
                   help="extra DNS name or IP address in every certificate (repeatable)")
    p.set_defaults(func=cmd_certs)

    p = sub.add_parser("check", help="the stability conditions (35), β_m and the P+d certificate")
    _scenario_args(p)
    p.add_argument("--case")
    p.add_argument("--setting", choices=SETTINGS)
    p.set_defaults(func=cmd_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as exc:
        print(f"teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a run that failed (a child process, the proxy, the link): its reason
        print(f"teleop {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"teleop {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
