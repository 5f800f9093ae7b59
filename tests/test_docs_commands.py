"""Every command the documentation shows is run here (README.md and docs/*.md, read at run time).

A command is a line of a fenced block (```) that starts with `teleop `, `make ` or `python -m`
(a `$ ` prompt is dropped, a trailing `# comment` too); a block fenced ```text shows what a
program printed (make bench's figures) and holds no commands. Each one is run as written, with these
substitutions only, so that the suite stays short and never writes into the repository:
- a run (`teleop simulate|launch|sweep`) gets `--duration 2` (replacing any other duration), or
  as long as its last `--dropout` window needs to end and the link to come back, whose lost
  messages are then checked in its metrics.json; a sweep at most `--seeds 1`;
- `teleop study` commands, which depend on each other (a run, then its --resume) and on a Dask
  scheduler, are docs/studies.md's only and run there by tests/teleop/studies/test_docs_studies.py;
  `teleop trial` commands (participants, then the summary) docs/trials.md's only, run by
  tests/teleop/trials/test_docs_trials.py;
- every output or certificate directory (`--out X`, `teleop certs X`, `--secure X`, `--run X`)
  becomes a directory of the test's own temporary tree (the same X, the same directory; `--force`
  added where it already exists, as the docs' repeated `--out runs/b_s2` needs);
- `...` standing for a run's arguments becomes `scenarios/test_b.toml --case s2 --out X`;
- placeholders of a running launch (`ID`, `PORT`, `HOST`, `--connect ...`): `teleop netem` commands
  run against a launch this test starts (secured as the command is: `--secure X` with X's
  certificates, `--insecure`, or the default), with its run id and endpoint; a command that names
  no endpoint is given the launch's;
- `--rerun connect [URL]` gets a viewer of its own (a Rerun gRPC server this test starts; `HOST`
  is 127.0.0.1); `--rerun spawn` runs without a display (it saves instead).
`make` targets are run through their own recipe where it is one teleop command (`make demo`), and
otherwise listed in COVERED with the test that covers them (checked to exist). A documented
command that none of this handles fails the test: a command documented and not tested is a defect.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import waits

from teleop.apps.launch import free_port
from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER

ROOT = Path(__file__).resolve().parents[1]
DURATION = "2"
LAUNCH_S = 3600         # the netem commands' launch: outlives them all (stopped when they are done)
RUN_TIMEOUT_S = 600
FOLLOWER_WIDTH = trajectory.width(PAPER, "follower")   # the follower's row of Test B's scheme

# make targets that are not one teleop command: which test (path::name) runs them, and how.
COVERED = {
    "test": ("the whole suite, which this harness is part of: CI (.ci/run) runs `make test` itself", ".ci/run", "make test"),
    "bench": ("`python -m teleop.apps.bench`; its flood row (tick lateness under a 10 kHz garbage flood) run short",
              "tests/teleop/apps/test_bench.py", "def test_flood_row"),
    "image": ("docker/build-image.sh, which the e2e suite's `image` fixture runs (Docker required in CI)",
              "tests/e2e/conftest.py", "def image("),
    "compose": ("run as `make compose` (shortened) by the e2e suite", "tests/e2e/test_compose.py",
                "def test_make_compose_runs_secured_on_a_fresh_clone"),
    "check": ("the fast tier: make test's suite less the e2e, realtime and slow tests, whose names "
              "tests/test_tiers.py checks", "tests/test_tiers.py", "def test_every_name_of_the_tiers_is_a_test"),
    "venv": ("every other make target depends on it", "Makefile", "venv: $(STAMP)"),
    "clean": ("removes .venv and runs/ only: not run here (it would remove this suite's interpreter)", "Makefile", "clean:"),
}


def documented_commands() -> list[tuple[str, int, str]]:
    """(file, line number, command) of every command shown in the docs, in order."""
    found = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        in_block = output = False
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if line.lstrip().startswith("```"):
                in_block = not in_block
                output = in_block and line.strip() == "```text"   # what a program printed, not commands
                continue
            text = line.strip()
            text = text[2:] if text.startswith("$ ") else text
            if in_block and not output and text.startswith(("teleop ", "make ", "python -m")):
                found.append((str(path.relative_to(ROOT)), n, text))
    return found


class Workspace:
    """The test's own tree: documented paths mapped into it, and the services commands need."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.launches: dict[tuple, dict] = {}
        self.viewer: subprocess.Popen | None = None
        self.viewer_url = ""
        self.ellipsis = 0

    def path(self, documented: str) -> Path:
        return self.tmp / "docs" / documented.strip("/").replace("..", "_")

    def certs(self, documented: str) -> Path:
        d = self.path(documented)
        if not (d / "ca.pem").exists():
            _ok(teleop("certs", str(d)))
        return d

    def rerun_url(self) -> str:
        if self.viewer is None:
            port = free_port()
            self.viewer = subprocess.Popen(
                [sys.executable, "-c", "import sys, time, rerun as rr; rr.init('docs-viewer'); "
                 f"rr.serve_grpc(grpc_port={port}); print('up', flush=True); time.sleep(3600)"],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            assert self.viewer.stdout.readline().strip() == "up"
            self.viewer_url = f"rerun+http://127.0.0.1:{port}/proxy"
        return self.viewer_url

    def launch(self, security: tuple) -> dict:
        """A real-time launch (Test B) secured as `security` says, running; its link.json."""
        if security not in self.launches:
            out = self.tmp / f"netem-launch-{len(self.launches)}"
            extra = (["--insecure"] if security[0] == "insecure" else [] if security[0] == "default"
                     else ["--secure", str(security[1])])
            proc = subprocess.Popen([sys.executable, "-m", "teleop.apps.cli", "launch", str(ROOT / "scenarios/test_b.toml"),
                                     "--duration", str(LAUNCH_S), "--rerun", "off", "--out", str(out), *extra],
                                    cwd=self.tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                    start_new_session=True)
            from teleop.net.linkfile import LinkFileError, read_link

            def link_info():
                try:
                    return read_link(out)
                except LinkFileError:
                    return None

            def follower_ticking():   # both sites joined through the proxy: it answers
                stage = next(self.tmp.glob(f".{out.name}.partial-*"), None)
                return stage is not None and waits.recorded_s(stage / "follower" / "rows.f64", FOLLOWER_WIDTH) > 0

            info = waits.until(link_info, 60, "the launch for netem commands writing link.json", procs=[proc])
            waits.until(follower_ticking, 60, "the launch for netem commands ticking", procs=[proc])
            self.launches[security] = {"proc": proc, "out": out, "info": info}
        return self.launches[security]

    def close(self) -> None:
        for run in self.launches.values():
            try:
                os.killpg(run["proc"].pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            run["proc"].wait(30)
        if self.viewer is not None:
            self.viewer.kill()
            self.viewer.wait()


def teleop(*args: str, cwd: Path = ROOT, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, env={**os.environ, **(env or {})})


def _ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, f"exit {proc.returncode}:\n{proc.stdout[-1500:]}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return proc


def _option(args: list[str], name: str) -> str | None:
    return args[args.index(name) + 1] if name in args and args.index(name) + 1 < len(args) else None


def _set(args: list[str], name: str, value: str) -> list[str]:
    if name in args:
        i = args.index(name)
        return [*args[:i + 1], value, *args[i + 2:]]
    return [*args, name, value]


def _map_run(args: list[str], ws: Workspace) -> list[str]:
    """A simulate, launch or sweep command made short and pointed into the workspace."""
    if "..." in args:
        i = args.index("...")
        args = [*args[:i], "scenarios/test_b.toml", "--case", "s2", *args[i + 1:]]
        if "--out" not in args:
            ws.ellipsis += 1
            args += ["--out", f"runs/ellipsis-{ws.ellipsis}"]
    args = _set(args, "--duration", str(_shortened_s(args)))
    if args[1] == "sweep":
        args = _set(args, "--seeds", "1")
    out = _option(args, "--out")
    if out is not None:
        target = ws.path(out)
        args = _set(args, "--out", str(target))
        if target.exists() and "--force" not in args:
            args.append("--force")
        target.parent.mkdir(parents=True, exist_ok=True)
    if "--secure" in args:
        args = _set(args, "--secure", str(ws.certs(_option(args, "--secure"))))
    if "--rerun" in args:
        i = args.index("--rerun")
        if args[i + 1] == "connect":
            url = args[i + 2] if i + 2 < len(args) and args[i + 2].startswith("rerun") else None
            rest = args[i + 3:] if url else args[i + 2:]
            args = [*args[:i + 2], ws.rerun_url(), *rest]
    return args


def _dropouts(args: list[str]) -> list[tuple[str, float, float]]:
    """The command's `--dropout WHICH:START_S:DURATION_S` windows."""
    found = []
    for i, a in enumerate(args[:-1]):
        if a == "--dropout":
            which, start, duration = args[i + 1].split(":")
            found.append((which, float(start), float(duration)))
    return found


def _shortened_s(args: list[str]) -> int:
    """A run's shortened duration: DURATION, or long enough for its last dropout to end and the
    link to come back (a second after), so that what the docs show it doing still happens."""
    return max([int(DURATION), *(math.ceil(start + duration + 1.0) for _, start, duration in _dropouts(args))])


def _check_effect(args: list[str]) -> None:
    """What a shortened run's documented options did, from its metrics.json: each --dropout window
    lost every message its direction sent in it (at 1 kHz, one per tick)."""
    windows = _dropouts(args)
    if not windows:
        return
    link = json.loads((Path(_option(args, "--out")) / "metrics.json").read_text())["link"]
    for which, _, duration in windows:
        for d in (("d1", "d2") if which == "both" else (which,)):
            lost = link[d]["realised"]["counts"]["lost"]
            assert lost >= round(duration * 1000), f"--dropout {which}:...:{duration}: {d} lost only {lost} messages"


def _map_netem(args: list[str], ws: Workspace) -> list[str]:
    """A `teleop netem` command pointed at a running launch secured as the command is."""
    if "--secure" in args:
        security = ("secure", ws.certs(_option(args, "--secure")))
        args = _set(args, "--secure", str(security[1]))
    elif "--insecure" in args:
        security = ("insecure",)
    else:
        security = ("default",)
    run = ws.launch(security)
    info = run["info"]
    if "--run" in args:
        args = _set(args, "--run", str(run["out"]))
    args = [info.run_id if a == "ID" else a for a in args]
    args = [a.replace("PORT", info.endpoint.rsplit(":", 1)[1]) for a in args]
    if "--connect" in args and _option(args, "--connect") == "...":
        args = _set(args, "--connect", info.endpoint)
    elif "--connect" not in args and "--run" not in args:
        args = [*args, "--connect", info.endpoint]
    return args


def run_documented(command: str, ws: Workspace) -> subprocess.CompletedProcess | str:
    """Run one documented command as the module docstring says; the process, or how it is covered."""
    args = shlex.split(command, comments=True)
    env = {k: "" for k in ("DISPLAY", "WAYLAND_DISPLAY")}
    if args[0] == "make":
        target = args[1] if len(args) > 1 else "demo"
        if target == "demo":
            recipe = _make_recipe(target)
            return run_documented(recipe, ws)
        if target in COVERED:
            how, where, marker = COVERED[target]
            assert marker in (ROOT / where).read_text(), f"make {target}: {where} has no {marker!r} (it was: {how})"
            return f"covered: {how} ({where})"
        raise AssertionError(f"`{command}`: no test covers make {target}")
    if args[:2] == ["python", "-m"]:
        args = ["teleop", *args[3:]] if args[2] == "teleop.apps.cli" else args
        if args[0] == "python":
            return _ok(subprocess.run([sys.executable, *args[1:], "--help"], cwd=ROOT, capture_output=True, text=True,
                                      timeout=60))
    assert args[0] == "teleop" and len(args) > 1, f"`{command}`: not a teleop command"
    sub = args[1]
    if sub in ("simulate", "launch", "sweep"):
        args = _map_run(args, ws)
    elif sub == "netem":
        args = _map_netem(args, ws)
    elif sub == "certs":
        target = ws.path(args[2])
        args = [*args[:2], str(target), *args[3:]]
    elif sub == "assemble":
        args = [*args[:2], str(ws.path(args[2])), *args[3:]]
    elif sub == "study":
        # A study's commands (one study's run, its --resume, --cluster) depend on each other and
        # on a scheduler: tests/teleop/studies/test_docs_studies.py runs docs/studies.md's in order,
        # shortened; a study command anywhere else has no rule here.
        where, marker = "tests/teleop/studies/test_docs_studies.py", 'PAGE = ROOT / "docs" / "studies.md"'
        assert command in (ROOT / "docs" / "studies.md").read_text(), f"`{command}`: no rule to run it outside docs/studies.md"
        assert marker in (ROOT / where).read_text(), f"`{command}`: {where} no longer runs docs/studies.md"
        return f"covered: run shortened, in order with the page's other study commands ({where})"
    elif sub == "trial":
        # A trial's commands (its participants one after the other, then its summary) depend on
        # each other: tests/teleop/trials/test_docs_trials.py runs docs/trials.md's in order, shortened.
        where, marker = "tests/teleop/trials/test_docs_trials.py", 'PAGE = ROOT / "docs" / "trials.md"'
        assert command in (ROOT / "docs" / "trials.md").read_text(), f"`{command}`: no rule to run it outside docs/trials.md"
        assert marker in (ROOT / where).read_text(), f"`{command}`: {where} no longer runs docs/trials.md"
        return f"covered: run shortened, in order with the page's other trial commands ({where})"
    elif sub not in ("check", "schemes", "operators", "compile"):
        raise AssertionError(f"`{command}`: no rule to run `teleop {sub}` here")
    proc = _ok(teleop(*args[1:], env=env))
    if sub in ("simulate", "launch"):
        _check_effect(args)
    return proc


def _make_recipe(target: str) -> str:
    """The one teleop command of a make target's recipe, in documented form."""
    text = (ROOT / "Makefile").read_text()
    m = re.search(rf"^{target}:.*\n((?:\t.*\n)+)", text, re.M)
    assert m, f"make {target}: no recipe"
    lines = [ln.strip() for ln in m.group(1).splitlines()]
    teleop_lines = [ln for ln in lines if "bin/teleop " in ln]
    assert len(teleop_lines) == 1, f"make {target}: not one teleop command: {lines}"
    cmd = re.sub(r"^\S*bin/teleop ", "teleop ", teleop_lines[0])
    return cmd.replace("$(OUT)", "runs")


COMMANDS = documented_commands()


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = Workspace(tmp_path_factory.mktemp("docs"))
    yield ws
    ws.close()


def test_the_docs_show_commands():
    assert len(COMMANDS) >= 5, COMMANDS


@pytest.mark.parametrize("where,line,command", COMMANDS, ids=[f"{f}:{n}" for f, n, _ in COMMANDS])
def test_documented_command_runs(where, line, command, workspace):
    result = run_documented(command, workspace)
    if isinstance(result, str):
        assert result.startswith("covered: ")


def test_an_unknown_documented_command_fails_the_harness(workspace):
    with pytest.raises(AssertionError, match="no test covers"):
        run_documented("make frobnicate", workspace)
    with pytest.raises(AssertionError, match="no rule"):
        run_documented("teleop frobnicate --out x", workspace)
