"""Fixtures of the end-to-end tests: the image, and Compose deployments of the co-simulation.

`image` (session) builds teleop:latest with docker/build-image.sh (the base is reused when its
recipe is unchanged; the project layer when the sources are). `deploy` makes Deployments: each
is one Compose project with its own name (`-p`), run directory and networks, always taken down
(`down -v --remove-orphans`) at the end of its test. `started` is a deployment brought up
detached and healthy, for tests that act on a running system (runtime profile changes; later
disconnects and kills):

    def test_something(started):
        d = started(duration=20)                    # netem, leader, follower healthy, ticking
        d.docker("kill", d.container("follower"))   # ... act on it ...
        codes = d.wait_exited()                     # {service: exit status}
        rc = d.report().returncode                  # assemble the run into d.run_dir

Without a reachable Docker engine and docker-compose the tests are skipped, unless
TELEOP_E2E=require (CI), when they fail. Timings are printed in the terminal summary.
"""

import itertools
import json
import os
import shutil
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import waits

ROOT = Path(__file__).resolve().parents[2]
IMAGE = os.environ.get("TELEOP_IMAGE", "teleop:latest")
SITES = ("netem", "leader", "follower")
BUILD_TIMEOUT_S = 1800
NO_BASE = 3   # docker/build-image.sh: no base image can be had here (no registry, no root or sudo)
_timings: list[tuple[str, float]] = []


def record_time(what: str, seconds: float) -> None:
    """Report `what` took `seconds` [s] in the terminal summary."""
    _timings.append((what, seconds))


@pytest.fixture(scope="session")
def timings():
    """timings(what, seconds): print it in the terminal summary."""
    return record_time


def pytest_terminal_summary(terminalreporter):
    if _timings:
        terminalreporter.section("e2e timings")
        for what, seconds in _timings:
            terminalreporter.write_line(f"{what}: {seconds:.1f} s")


def _docker_missing() -> str | None:
    for tool in ("docker", "docker-compose"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    if subprocess.run(["docker", "info"], capture_output=True, timeout=60).returncode != 0:
        return "the Docker daemon is not reachable (docker info failed)"
    return None


@pytest.fixture(scope="session")
def image() -> str:
    """The project image, built (or found up to date) once per session."""
    missing = _docker_missing()
    if missing:
        if os.environ.get("TELEOP_E2E") == "require":
            pytest.fail(f"TELEOP_E2E=require but {missing}")
        pytest.skip(f"end-to-end tests need Docker: {missing}")
    t0 = time.monotonic()
    proc = subprocess.run(["bash", "docker/build-image.sh"], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "TELEOP_IMAGE": IMAGE}, timeout=BUILD_TIMEOUT_S)
    if proc.returncode == NO_BASE and os.environ.get("TELEOP_E2E") != "require":
        pytest.skip(f"end-to-end tests need an image base: {proc.stderr.strip().splitlines()[-1]}")
    if proc.returncode != 0:
        pytest.fail(f"docker/build-image.sh failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    record_time(f"image {IMAGE} build", time.monotonic() - t0)
    for line in proc.stderr.splitlines():  # "build-image: base teleop-base:HASH: 0.4 s" (56 s when built cold)
        if line.startswith(("build-image: base", "build-image: project")):
            what, seconds = line.rsplit(":", 1)
            record_time(f"  {what}", float(seconds.split()[0]))
    return IMAGE


@dataclass
class Deployment:
    """One Compose project of the co-simulation: name, run directory (on the host) and environment."""

    name: str
    run_dir: Path
    env: dict[str, str]
    run_id: str = "compose"
    _ids: dict[str, str] = field(default_factory=dict)

    def compose(self, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess:
        proc = subprocess.run(["docker-compose", "-p", self.name, *args], cwd=ROOT, env=self.env,
                              capture_output=True, text=True, timeout=timeout)
        if check and proc.returncode != 0:
            raise AssertionError(f"docker-compose {' '.join(args)} exited {proc.returncode}:\n"
                                 f"{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}\n{self.logs()}")
        return proc

    def docker(self, *args: str, timeout: float = 60, check: bool = True) -> subprocess.CompletedProcess:
        proc = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)
        if check and proc.returncode != 0:
            raise AssertionError(f"docker {' '.join(args)} exited {proc.returncode}: {proc.stderr[-2000:]}")
        return proc

    def containers(self) -> list[dict]:
        """Every container of the project: id, service, status, exit code, health (None without)."""
        ids = self.docker("ps", "-aq", "--filter", f"label=com.docker.compose.project={self.name}").stdout.split()
        if not ids:
            return []
        out = []
        for c in json.loads(self.docker("inspect", *ids).stdout):
            health = c["State"].get("Health")
            out.append({"id": c["Id"], "name": c["Name"].lstrip("/"),
                        "service": c["Config"]["Labels"].get("com.docker.compose.service"),
                        "oneoff": c["Config"]["Labels"].get("com.docker.compose.oneoff") == "True",
                        "status": c["State"]["Status"], "exit": c["State"]["ExitCode"],
                        "health": health["Status"] if health else None,
                        "health_log": health["Log"][-1]["Output"].strip() if health and health["Log"] else None})
        return out

    def networks(self) -> list[str]:
        return self.docker("network", "ls", "-q", "--filter",
                           f"label=com.docker.compose.project={self.name}").stdout.split()

    def container(self, service: str) -> str:
        """The id of the service's (non one-off) container."""
        for c in self.containers():
            if c["service"] == service and not c["oneoff"]:
                return c["id"]
        raise AssertionError(f"{self.name}: no container for {service}")

    def up_detached(self, *services: str) -> None:
        self.compose("up", "-d", *services)

    def wait_healthy(self, services=SITES, timeout_s: float = 120) -> float:
        """Wait until every one of `services` is healthy; the seconds it took."""
        t0 = time.monotonic()

        def state():
            return {c["service"]: c for c in self.containers() if c["service"] in services and not c["oneoff"]}

        def settled():   # (state, healthy) once every one is healthy or one has exited (it never will be)
            now = state()
            healthy = len(now) == len(services) and all(c["health"] == "healthy" for c in now.values())
            return (healthy or any(c["status"] == "exited" for c in now.values())) and (now, healthy)

        try:
            now, healthy = waits.until(settled, timeout_s, "healthy", poll_s=0.5)
        except AssertionError:
            now, healthy = state(), False
        if not healthy:
            raise AssertionError(f"{self.name}: not healthy after {time.monotonic() - t0:.0f} s: "
                                 + ", ".join(f"{s} {c['status']}/{c['health']} ({c['health_log']})"
                                             for s, c in now.items()) + "\n" + self.logs())
        return time.monotonic() - t0

    def wait_exited(self, services=SITES, timeout_s: float = 300) -> dict[str, int]:
        """Wait until every one of `services` has exited; their exit statuses."""
        ids = {s: self.container(s) for s in services}
        codes = self.docker("wait", *ids.values(), timeout=timeout_s).stdout.split()
        return {s: int(code) for s, code in zip(ids, codes)}

    def run_through(self, timeout_s: float = 600) -> subprocess.CompletedProcess:
        """`up --exit-code-from report report`: the whole run from nothing, then its assembly."""
        return self.compose("up", "--exit-code-from", "report", "report", timeout=timeout_s, check=False)

    def report(self, timeout_s: float = 300) -> subprocess.CompletedProcess:
        """The assembly alone, in a one-shot container, once the processes have exited (`up report`
        would start the exited ones again: a second run over the first one's outputs)."""
        return self.compose("run", "--rm", "--no-deps", "-T", "report", timeout=timeout_s, check=False)

    def operator(self, *args: str) -> subprocess.CompletedProcess:
        """`teleop ARGS` in the operator's one-shot container (the follower's network only, the
        operator's certificate at /certs)."""
        return self.compose("run", "--rm", "--no-deps", "-T", "operator", "teleop", *args, check=False)

    def logs(self) -> str:
        proc = subprocess.run(["docker-compose", "-p", self.name, "logs", "--no-color", "--tail", "15"],
                              cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=60)
        return proc.stdout[-6000:]

    def down(self) -> None:
        self.compose("down", "-v", "--remove-orphans", "--timeout", "10", check=False)


_counter = itertools.count()


@pytest.fixture(scope="session")
def new_deployment(image):
    """new_deployment(run_dir, duration=10, case="s2", ...) -> a Deployment (not started) writing
    into run_dir. Keyword arguments become TELEOP_* variables (duration -> TELEOP_DURATION). The
    caller takes it down; `deploy` does that for you."""

    def make(run_dir: Path, **settings) -> Deployment:
        from teleop.net import certs

        name = f"teleop-e2e-{uuid.uuid4().hex[:8]}-{next(_counter)}"
        run_dir.mkdir(parents=True, exist_ok=True)
        cert_dir = run_dir.parent / f"{run_dir.name}-certs"   # the deployment runs secured, as by default
        certs.create(cert_dir, bundles=True)
        env = {**os.environ, "TELEOP_IMAGE": image, "TELEOP_RUN_DIR": str(run_dir), "TELEOP_CERTS": str(cert_dir),
               "TELEOP_UID": str(os.getuid()), "TELEOP_GID": str(os.getgid())}
        env.update({f"TELEOP_{k.upper()}": str(v) for k, v in settings.items()})
        return Deployment(name, run_dir, env, run_id=env.get("TELEOP_RUN_ID", "compose"))

    return make


@pytest.fixture
def deploy(new_deployment, tmp_path):
    """deploy(**settings) -> a Deployment (not started) writing into a fresh directory of tmp_path;
    every deployment made is taken down at the end of the test, whatever happened."""
    made: list[Deployment] = []

    def make(**settings) -> Deployment:
        d = new_deployment(tmp_path / f"run{len(made)}", **settings)
        made.append(d)
        return d

    yield make
    for d in made:
        d.down()


@pytest.fixture
def started(deploy):
    """started(**settings) -> a Deployment whose netem, leader and follower are up and healthy."""

    def start(**settings) -> Deployment:
        d = deploy(**settings)
        t0 = time.monotonic()
        d.up_detached(*SITES)
        d.wait_healthy()
        record_time(f"{d.name}: up -d to netem, leader, follower healthy", time.monotonic() - t0)
        return d

    return start
