"""The `teleop` command: simulate, sweep and check (launch and netem come with the networked system).

A user mistake (bad scenario, unknown case, invalid profile, unknown --set key, occupied output
directory) exits with status 2 and one line naming the problem; nothing is written.
"""

import argparse
import sys
import time
from pathlib import Path

from netem.profiles import ProfileError
from teleop.outputs import OutputError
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


def cmd_simulate(args) -> int:
    from teleop import scenario, system
    from teleop.report import write_run

    sc = scenario.load(args.scenario, args.overrides)
    rs = system.spec(sc, args.case, args.setting, args.seed, args.duration)
    system.link(rs)  # validate the profiles before any work
    from teleop import runner

    t0 = time.perf_counter()
    result = runner.simulate(rs)
    elapsed = time.perf_counter() - t0
    write_run(args.out, result.spec, result.trajectory, result.metrics, args.force, extra={"wall_s": elapsed})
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

    overrides = list(args.overrides)
    if args.netem:
        overrides += [f"delay.d1={args.netem}", f"delay.d2={args.netem}"]
    sc = scenario.load(args.scenario, overrides)
    rs = system.spec(sc, args.case, args.setting, args.seed, args.duration)
    m = launch(rs, args.scenario, overrides, args.clock, args.out, args.direct, args.force, args.run_id)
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
    request = {"op": "get"} if args.action == "get" else {"op": "set", "direction": args.direction,
                                                          "profile": args.profile}
    conf = transport.make_config("client", args.connect or [transport.DEFAULT_ENDPOINT], (),
                                 connect_timeout_ms=3000)
    with transport.Link(conf) as link:
        replies = link.query(keys.control, wire.encode_obj(request), timeout_s=3.0)
    if not replies:
        raise NetemError(f"no proxy answered for run '{args.run_id}' at {', '.join(args.connect or [transport.DEFAULT_ENDPOINT])}")
    reply = wire.decode_obj(replies[0])
    if not reply.get("ok"):
        raise NetemError(f"refused: {reply.get('error')}")
    for name, d in reply["directions"].items():
        print(f"{name}: {d['profile']} (epoch {d['epoch']}, bound {d['bound_s']:g} s; sent {d['sent']}, "
              f"delivered {d['delivered']}, dropped {d['dropped']})")
    return 0


class NetemError(RuntimeError):
    pass


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="teleop", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="run one scenario in-process")
    _scenario_args(p)
    _run_args(p)
    _out_args(p)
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
    _out_args(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--netem", metavar="PROFILE", help="inline delay profile for both directions")
    group.add_argument("--direct", action="store_true", help="no proxy: the sites talk to each other")
    p.add_argument("--run-id", help="run id (namespaces every key); default: generated")
    p.set_defaults(func=cmd_launch)

    p = sub.add_parser("netem", help="read or change the running proxy's delay profile")
    p.add_argument("action", choices=("get", "set"))
    p.add_argument("profile", nargs="?", help="inline profile (set), e.g. constant:0.2")
    p.add_argument("--run-id", required=True)
    p.add_argument("--direction", choices=("d1", "d2", "both"), default="both")
    p.add_argument("--connect", action="append", default=[], help="the proxy's endpoint")
    p.set_defaults(func=cmd_netem)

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
