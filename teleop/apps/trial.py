"""`teleop trial`: one participant through every condition of a trial file, a `teleop launch`
each, in the participant's counterbalanced order (teleop/trials/, docs/trials.md).

This module is the command's face: its options, and the run of one condition as a launch. What a
trial is, its order, its table and its figure are teleop.trials'; they are imported when the
command runs, so that every other `teleop` command starts without them.
"""

from pathlib import Path

from teleop.errors import UserError, started
from teleop.recording import add_rerun_args
from teleop.results.record import add_record_args


def add_parser(sub) -> None:
    p = sub.add_parser("trial", help="a trial with people: every condition of a trial file for one participant, in "
                                     "a counterbalanced order, a launch each (docs/trials.md)")
    p.add_argument("trial", type=Path, nargs="?", help="trial TOML file, e.g. scenarios/trials/example.toml")
    p.add_argument("--participant", metavar="ID",
                   help="the participant's ID (letters, digits, _ . + -): their runs go to DIR/ID/")
    p.add_argument("--index", type=int, metavar="K",
                   help="the participant's index in the order's design (0, 1, ...); default: the ID's position "
                        "in [trial] participants (0 first)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="trial directory, shared by every participant: trial.json, DIR/ID/<condition>/, "
                        "trials.parquet, trials.png, summary.md")
    p.add_argument("--yes", action="store_true",
                   help="start each condition at once: no ready screen before the runs of a person's trial "
                        "(by default the participant's ready page and the terminal wait before each)")
    p.add_argument("--summary", type=Path, metavar="DIR",
                   help="only redraw DIR/trials.png and DIR/summary.md from DIR/trials.parquet (no trial file)")
    add_rerun_args(p, default="save")
    add_record_args(p)
    p.set_defaults(func=cmd_trial)


def cmd_trial(args) -> int:
    from teleop.trials import runner, summary, table

    if args.summary is not None:
        if args.trial or args.participant or args.out:
            raise UserError("--summary DIR redraws a trial directory's figure and summary alone: no trial file, "
                            "--participant or --out with it")
        for path in summary.write(args.summary, runner.described(args.summary), table.read(args.summary)):
            print(path)
        return 0
    if args.trial is None or args.participant is None or args.out is None:
        raise UserError("a trial needs TRIAL.toml, --participant ID and --out DIR (or --summary DIR alone)")
    from teleop import recording
    from teleop.apps.launch import launch
    from teleop.kernels import jit
    from teleop.results import record
    from teleop.trials import spec

    record.level(args.record)
    if args.rerun.mode == "connect" and not recording.viewer_listening(args.rerun.url):
        raise UserError(f"--rerun connect {args.rerun.url}: no viewer listening there (start one with `rerun`)")
    trial = spec.load(args.trial)
    index = trial.index_of(args.participant, args.index)
    runner.open_dir(args.out, trial)
    runner.check_index(table.read(args.out), args.participant, index, args.out)
    jit.announce_compilation("teleop trial")
    started()   # it runs on (teleop.errors.started)

    def run(condition: spec.Condition, run_dir: Path) -> dict:
        return launch(condition.spec, condition.course_file, list(condition.overrides), trial.clock, run_dir,
                      direct=False, force=False, rerun=args.rerun, level=args.record)

    if trial.live and not args.yes:
        from teleop.trials import ready

        with ready.Screen(trial, args.participant) as screen:
            ran = runner.run_participant(trial, args.participant, index, args.out, run, screen)
    else:
        ran = runner.run_participant(trial, args.participant, index, args.out, run)
    rows = table.read(args.out)
    summary.write(args.out, trial.describe(), rows)
    mine = [r for r in rows if r["participant"] == args.participant]
    failed = sum(r["error"] is not None for r in mine)
    print(f"trial {trial.name}, {args.participant} (index {index}): {len(mine)} of {len(trial.conditions)} "
          f"conditions done ({ran} now, {failed} failed) -> {args.out / table.TABLE}, {args.out / summary.FIGURE}")
    return 0

