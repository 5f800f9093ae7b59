"""The `teleop` command: simulate, sweep, study, trial, check, launch, netem, assemble, certs, compile, schemes and operators.

A user mistake (bad scenario, unknown case, invalid profile, unknown --set key, occupied output
directory) exits with status 2 and one line naming the problem; nothing is written. A run that
could not go on (a child process, the proxy or the link gone) exits with status 1 and one line of
its reason; anything else is a bug: status 1 and one line naming the file that holds its traceback
(teleop.errors).

Over ~400 lines for one reason: most of it is the parser of its twelve commands, read as one
(build_parser); the options they share are teleop/apps/options.py.
"""

import gc

if __name__ == "__main__":   # python -m teleop.apps.cli: as the `teleop` script starts (teleop/apps/start.py)
    gc.disable()

import argparse
import sys
import time
from pathlib import Path
from typing import NoReturn

from teleop.apps import options, trial
from teleop.errors import USER_ERRORS, RunFailure, leave, report_bug, started
from teleop.kernels import jit
from teleop.net.flags import add_scheme_arg
from teleop.recording import add_rerun_args
from teleop.results.record import add_record_args


INSECURE_WARNING = ("teleop launch: warning: --insecure: plain tcp without authentication; any process that can reach the "
                    "endpoint can join the run, read it and drive the robot")


def cmd_simulate(args) -> int:
    from teleop.config import scenario, system
    from teleop.results.outputs import check_target
    from teleop.results.report import write_run

    sc = scenario.load(args.scenario, options.with_operator(args, options.with_link(args, args.overrides)))
    options.check_operator(args, sc, simulate=True)
    rs = system.spec(sc, args.case, args.scheme, args.seed, args.duration)
    options.check_memory(rs)
    system.link(rs)  # validate the profiles before any work
    check_target(args.out, args.force)
    options.check_viewer(args.rerun)
    from teleop.runners import inprocess as runner

    _compiling(args)
    t0 = time.perf_counter()
    result = runner.simulate(rs, args.run_id, args.threads or runner.default_threads())
    elapsed = time.perf_counter() - t0
    if args.figures or args.rerun.mode != "off":
        started()   # figures and recordings make objects in cycles, as long as the run (teleop.errors.started)

    def also(stage):
        if args.figures:
            from teleop.results import figures

            figures.link_figure(result.link_series, stage / "link.png", f"{sc.name} {rs.case} scheme {rs.scheme}")
        if args.rerun.mode != "off":
            from teleop import recording

            recording.record_simulation(args.rerun, rs, result.trajectory, result.metrics.get("events", []), stage,
                                        link=result.link_series)
    write_run(args.out, result.spec, result.trajectory, result.metrics, args.force, extra={"wall_s": elapsed},
              also=also, figures=args.figures)
    m = result.metrics
    print(f"{sc.name} {rs.case} scheme {rs.scheme}: {rs.duration_s:g} s simulated in {elapsed:.2f} s | "
          f"RMS ‖q̇_m‖ {m['rms_qdot_m']:.4f}  ‖ż_s‖ {m['rms_zdot_s']:.4f}  e_v {m['rms_e_v']:.4f}  "
          f"e_ω {m['rms_e_w']:.4f}" + _certificate_note(m["link"]) + f" -> {args.out}")
    _task_line(m)
    return 0


def _task_line(m: dict) -> None:
    """A run with a [task]: its line under the summary's (teleop/results/task.py)."""
    if "task" in m:
        from teleop.results.task import task_line

        print(task_line(m["task"]))


def _certificate_note(link: dict) -> str:
    """The summary line's word on Assumption 3: nothing when it holds in both directions."""
    broken = [f"{d} (t = {v['assumption3']['first_violation_t_s']:.3f} s: max d {v['assumption3']['max_delay_s']:.3g} s, "
              f"max |ḋ| {v['assumption3']['max_rate']:.3g})" for d, v in link.items() if not v["assumption3"]["holds"]]
    return (" | Assumption 3 broken in " + ", ".join(broken)
            + ": the stability certificate (35) does not cover this run") if broken else ""


def cmd_sweep(args) -> int:
    from teleop.config import scenario, system
    from teleop.results.outputs import check_target
    from teleop.studies.sweep import run_sweep

    sc = scenario.load(args.scenario, args.overrides)
    check_target(args.out, args.force)
    for case in sc.cases:   # one run at a time per worker: the longest must fit
        options.check_memory(system.spec(sc, case, None, None, args.duration))
    _compiling(args)
    started()   # it runs on (teleop.errors.started)
    run_sweep(args.scenario, args.overrides, args.out, seeds=args.seeds, jobs=args.workers, duration_s=args.duration,
              force=args.force, cluster=args.cluster)
    return 0


def _interrupt_on_sigterm() -> None:
    """SIGTERM as Ctrl-C: the cluster is shut down on the way out; the rows written stay."""
    import signal

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)


def cmd_study(args) -> int:
    from teleop.studies import engine, spec

    _interrupt_on_sigterm()
    study = spec.load(args.study)
    _compiling(args)
    started()   # it runs on (teleop.errors.started)
    outcome = engine.run_study(study, args.out, resume=args.resume, cluster=args.cluster, workers=args.workers,
                               force=args.force)
    print(f"study {study.name}: {len(outcome.rows)} rows ({outcome.ran} run now, {outcome.skipped} already done, "
          f"{outcome.failed} failed) -> {args.out}")
    return 0


CERTIFIED = ("A", "B", "pd")   # the schemes whose stability (35), β_m and the P+d certificate state


def cmd_check(args) -> int:
    from teleop import schemes
    from teleop.config import scenario, stability, system

    sc = scenario.load(args.scenario, args.overrides)
    cases = [args.case] if args.case else list(sc.cases)
    names = [args.scheme] if args.scheme else list(CERTIFIED)
    for case in cases:
        sc.bounds(case)
    certified = [s for s in names if s in CERTIFIED]
    if certified:
        print(stability.format_table(sc, cases, certified))
    for name in names:
        if name not in CERTIFIED:
            scheme = schemes.get(name)   # an unknown name: the registry's error, naming the known ones
            print(f"scheme {scheme.name}: the conditions (35), β_m and the P+d certificate are those of the "
                  f"paper's laws (A, B, pd) and do not certify it; its own argument: "
                  f"{scheme.reference or 'none stated by the scheme'}. The link's Assumption 3 is checked for it as for any "
                  f"scheme.")

    for case in cases:
        rs = system.spec(sc, case, names[0])
        for d, a3 in system.assumption3(rs).items():
            if not a3["holds"]:
                print(f"{case} {d}: the delay profile breaks Assumption 3 (0 ≤ d ≤ T, |ḋ| ≤ μ = {sc.delay.mu:g}) from "
                      f"t = {a3['first_violation_t_s']:.3f} s (max d {a3['max_delay_s']:.3g} s, max |ḋ| "
                      f"{a3['max_rate']:.3g}): the stability certificate (35) does not cover a run on it")
    return 0


def cmd_compile(args) -> int:
    from teleop.apps import precompile
    from teleop.config import scenario, system

    sc = scenario.load(args.scenario, args.overrides)
    # The scheme names as a run resolves them (a mistake is one line, before anything runs).
    names = list(dict.fromkeys(system.spec(sc, None, s).scheme for s in args.schemes or [None]))
    try:
        return precompile.main(args.scenario, args.overrides, names, args.force)
    except RunFailure as exc:
        print(f"teleop compile: error: {exc}", file=sys.stderr)
        return 1


def cmd_schemes(args) -> int:
    from teleop import schemes

    known = schemes.available()
    width = max(len(n) for n in known)
    for name, scheme in known.items():
        where = f"[schemes.{scheme.table}]" if scheme.table else "the paper's tables"
        print(f"{name:<{width}}  {scheme.summary} ({where})")
    return 0


def cmd_operators(args) -> int:
    from teleop.operator import sources

    known = sources.available()
    width = max(len(n) for n in known)
    for name, kind in known.items():
        print(f"{name:<{width}}  {'live' if kind.live else 'simulate or launch':<18}  {kind.summary}")
    return 0


def cmd_launch(args) -> int:
    from teleop.apps.launch import launch
    from teleop.config import scenario, system
    from teleop.results import record

    record.level(args.record)   # before any work
    overrides = options.with_operator(args, options.with_link(args, args.overrides))
    sc = scenario.load(args.scenario, overrides)
    options.check_operator(args, sc, simulate=False)
    rs = system.spec(sc, args.case, args.scheme, args.seed, args.duration)
    options.check_memory(rs)
    options.check_viewer(args.rerun)
    if args.insecure:
        print(INSECURE_WARNING, file=sys.stderr, flush=True)
    _compiling(args)
    started()   # it runs on (teleop.errors.started)
    m = launch(rs, args.scenario, overrides, args.clock, args.out, args.direct, args.force, args.run_id,
               secure=args.secure, rerun=args.rerun, rt_priority=args.rt_priority, insecure=args.insecure,
               level=args.record, console_bind=args.console_bind)
    line = (f"{sc.name} {rs.case} scheme {rs.scheme} ({args.clock}{', direct' if args.direct else ''}): "
            f"{rs.duration_s:g} s in {m['wall_s']:.1f} s | RMS ‖q̇_m‖ {m['rms_qdot_m']:.4f}  ‖ż_s‖ {m['rms_zdot_s']:.4f}  "
            f"e_v {m['rms_e_v']:.4f}  e_ω {m['rms_e_w']:.4f}")
    if m["timing"]:
        lt = {s: m["timing"][s]["tick_lateness_ms"]["p99"] for s in ("leader", "follower")}
        de = {d: m["link"][d]["delay_error_ms"]["p99"] for d in ("d1", "d2")}
        line += f" | lateness p99 {lt['leader']:.2f}/{lt['follower']:.2f} ms, delay error p99 {de['d1']:.2f}/{de['d2']:.2f} ms"
    print(line + _certificate_note(m["link"]) + f" -> {args.out}")
    _task_line(m)
    return 0


def cmd_netem(args) -> int:
    from netem import control

    target = control.find_run(args.run, args.run_id, args.connect, args.secure, args.insecure)
    request = control.get_request() if args.action == "get" else control.set_request(args.direction, args.profile)
    for line in control.direction_lines(control.ask(target, args.identity, request)):
        print(line)
    return 0


def cmd_assemble(args) -> int:
    from teleop.results.assemble import assemble_dir, keep_as_parquet

    started()   # its figures make objects in cycles, as long as the run (teleop.errors.started)
    m, problems = assemble_dir(args.dir, args.scenario)
    for kept in keep_as_parquet(args.dir, m["direct"]):   # rows.f64 stay: the run can be assembled again
        print(f"teleop assemble: warning: {kept}", file=sys.stderr)
    print(f"{m['scenario']} {m['case']} scheme {m['scheme']} ({m['clock']}): {m['duration']:g} s | "
          f"RMS ‖q̇_m‖ {m['rms_qdot_m']:.4f}  ‖ż_s‖ {m['rms_zdot_s']:.4f}  e_v {m['rms_e_v']:.4f}  "
          f"e_ω {m['rms_e_w']:.4f} -> {args.dir}")
    for problem in problems:
        print(f"teleop assemble: incomplete run: {problem}", file=sys.stderr)
    return 1 if problems else 0


def cmd_certs(args) -> int:
    from teleop.net import certs

    written = certs.create(args.dir, args.names or certs.IDENTITIES, days=args.days, new_ca=args.new_ca,
                           extra_sans=args.san, bundles=args.bundles)
    for path in written:
        if not path.name.endswith("-key.pem"):
            print(certs.describe(path))
    print(f"-> {args.dir} (keys mode 0600; ca-key.pem issues certificates: keep it off the hosts that run the processes)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="teleop", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="run one scenario in-process")
    options.scenario_args(p)
    options.run_args(p)
    options.link_args(p)
    options.operator_args(p, simulate=True)
    p.add_argument("--run-id", default="simulate",
                   help="the run id; with rate= it sets the messages' wire size (a lockstep launch with the same id "
                        "imposes the same); default simulate")
    options.out_args(p)
    p.add_argument("--threads", type=int, choices=(1, 2),
                   help="2: each site in a thread of its own, where the delays let them run apart (the same "
                        "results); default 2 where this process may use two CPUs or more and other work does not "
                        "keep them busy, else 1")
    p.add_argument("--figures", action="store_true",
                   help="also draw evolution.png (Figures 5-6), weights.png (Figure 7) and path.png")
    add_rerun_args(p, default="off")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("sweep", help="Test C: every case and scheme over several seeds")
    options.scenario_args(p)
    options.out_args(p)
    p.add_argument("--seeds", type=int, help="initial conditions and V seeds per case; default [sweep] seeds")
    p.add_argument("--workers", "--jobs", dest="workers", type=int, metavar="N",
                   help="local worker processes (default: one per CPU this process may use, as for `teleop study`)")
    p.add_argument("--duration", type=float, help="simulated seconds per run; default: the scenario's")
    p.add_argument("--cluster", metavar="tcp://HOST:8786", help="a running Dask scheduler instead of local workers")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("study", help="a parameter study: every point of the study file's axes a run, on Dask "
                                     "(docs/studies.md)")
    p.add_argument("study", type=Path, help="study TOML file, e.g. scenarios/studies/delay_bound.toml")
    p.add_argument("--out", type=Path, required=True,
                   help="study directory: results.parquet (written as runs finish), study.png, summary.md")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true", help="finish the study in --out: runs already there are skipped")
    group.add_argument("--force", action="store_true", help="replace a non-empty --out")
    p.add_argument("--cluster", metavar="tcp://HOST:8786",
                   help="submit to this running Dask scheduler; default: a local cluster on this machine")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: one per CPU this process may use); with --cluster, wait for N "
                        "to join")
    p.set_defaults(func=cmd_study)

    trial.add_parser(sub)

    p = sub.add_parser("launch", help="the networked co-simulation: proxy, leader and follower processes")
    options.scenario_args(p)
    options.run_args(p)
    options.link_args(p)
    options.operator_args(p, simulate=False)
    options.out_args(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: every tick paced by the wall clock (default); lockstep: virtual time, each tick "
                        "when the other site's messages are in, equal to `teleop simulate` bit for bit")
    p.add_argument("--direct", action="store_true", help="no proxy: the sites talk to each other")
    p.add_argument("--console-bind", default="127.0.0.1", metavar="ADDR",
                   help="where the operator's console listens (default 127.0.0.1, this machine only); another "
                        "address is warned of and served over TLS with the run's certificates")
    p.add_argument("--run-id", help="run id (namespaces every key); default: generated")
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--secure", type=Path, metavar="CERTDIR",
                     help="use the certificates of CERTDIR (teleop certs) instead of the run's own; by default a "
                          "fresh authority and one certificate per process in OUT/certs: mutual TLS on every "
                          "link, access rules in the router")
    sec.add_argument("--insecure", action="store_true",
                     help="plain tcp, no authentication: any process on this machine can join and drive the run")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="real time: every process under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or "
                        "ulimit -r >= N); default: the normal scheduler")
    add_rerun_args(p, default="save")
    add_record_args(p)
    p.set_defaults(func=cmd_launch)

    p = sub.add_parser("netem", help="read or change the running proxy's delay profile")
    # get and set as sub-commands: an optional positional PROFILE after the options
    # (`set --run-id ID constant:0.2`) is not parsed by argparse otherwise.
    actions = p.add_subparsers(dest="action", required=True)
    for action in ("get", "set"):
        q = actions.add_parser(action, help="the running profiles" if action == "get" else "a new profile")
        if action == "set":
            q.add_argument("profile", help="an inline profile, e.g. constant:0.2 or \"constant:0.2;loss=bernoulli:p=0.05;dropout=30:0.6\", or a .toml profile file (scenarios/profiles/)")
            q.add_argument("--direction", choices=("d1", "d2", "both"), default="both",
                           help="which direction's profile: d1 follower -> leader, d2 leader -> follower (default both)")
        q.add_argument("--run", type=Path, metavar="DIR",
                       help="a local launch's output directory, running or done: its DIR/link.json gives the run id, "
                            "the endpoint and the operator's certificate")
        q.add_argument("--run-id", help="the run's id (teleop launch prints it), when --run does not give it")
        q.add_argument("--connect", action="append", default=[], help="the proxy's endpoint")
        sec = q.add_mutually_exclusive_group()
        sec.add_argument("--secure", type=Path, metavar="CERTDIR", help="a secured proxy: TLS with a certificate from CERTDIR")
        sec.add_argument("--insecure", action="store_true", help="a proxy on plain tcp (teleop launch --insecure)")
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
    p.add_argument("--bundles", action="store_true",
                   help="also DIR/NAME/ per identity with just what that process reads (ca.pem, NAME.pem, "
                        "NAME-key.pem): one directory to mount into each container")
    p.set_defaults(func=cmd_certs)

    p = sub.add_parser("check", help="the stability conditions (35), β_m and the P+d certificate")
    options.scenario_args(p)
    p.add_argument("--case", help="one delay case (s0, s1, ...); default: every case of the scenario")
    add_scheme_arg(p, "a scheme (`teleop schemes`); default: A, B and pd, the schemes (35) certifies")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("compile", help="compile the kernels of this version of the sources once, ahead of the first "
                                       "command (make and the image build run it)")
    options.scenario_args(p)
    add_scheme_arg(p, "a scheme to compile (repeatable); default: the scenario's [control] scheme", dest="schemes",
                   action="append", default=[])
    p.add_argument("--force", action="store_true", help="run the compiling commands even if this command has "
                                                        "compiled these schemes for this version before")
    p.set_defaults(func=cmd_compile)

    p = sub.add_parser("schemes", help="the control schemes --scheme can select, a line each")
    p.set_defaults(func=cmd_schemes)

    p = sub.add_parser("operators", help="the operator sources --operator can select, a line each")
    p.set_defaults(func=cmd_operators)
    return parser


def _compiling(args) -> None:
    """The one-line notice of a first compilation, once the command's input has been checked (a
    user mistake gets its one line of error and nothing else)."""
    jit.announce_compilation(f"teleop {args.command}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as exc:
        print(f"teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"teleop {args.command}: error: not enough memory for this run (a --duration too long?)", file=sys.stderr)
        return 2
    except OSError as exc:  # the environment refused (a file, a directory, the disk): what and where
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"teleop {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except RunFailure as exc:  # a run that failed (a child process, the proxy, the link): its reason
        print(f"teleop {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"teleop {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:   # neither the user's input nor the run's surroundings: a bug
        return report_bug(f"teleop {args.command}", exc)


def program() -> NoReturn:
    """The `teleop` command (main, then `teleop.errors.leave`)."""
    leave(main())


if __name__ == "__main__":
    program()
