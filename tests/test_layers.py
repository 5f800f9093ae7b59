"""The layers import one way: every import of the project's own modules (read with ast, including
the ones inside functions) points to the importer's own layer or to a lower level.

LEVELS below is the one table of allowed dependencies. A module belongs to the layer of its longest
matching prefix; it may import its own layer and any layer of a lower level, nothing sideways
(the three sites do not import each other) and nothing up. A new package needs a line here.
"""

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("teleop", "leader_site", "follower_site", "netem")

# Bottom to top. The processes (the proxy, the generic site loop, the runners) sit above the
# libraries they drive; the packages' `__main__` entry points above the process each one runs.
LEVELS = (
    ("teleop.errors",),                                # the errors every program reports (imports nothing)
    ("teleop.kernels",),                               # Numba set-up, signals, FLNN
    ("teleop.host",),                                  # the host's facts: usable CPUs, CPU pressure, steal
    ("teleop.operator",),                              # the operator's arm model, axis mapping, safety rules
    ("leader_site", "follower_site", "netem"),         # plants, controllers, ticks; delay, loss, release
    ("teleop.link",),                                  # exchange tick, supervision, Kalman bridge
    ("teleop.config",),                                # scenario, stability
    ("teleop.schemes",),                               # control schemes: the interface, the paper's, the classics
    ("teleop.config.system",),                         # RunSpec assembly (the run's scheme among the rest)
    ("teleop.net", "teleop.results"),                  # wire, transport, certs, pacing; trajectory, metrics
    ("teleop.recording",),                             # Rerun
    ("netem.proxy",),                                  # the proxy: what it does with each message
    ("teleop.site", "teleop.runners", "netem.serve",   # the site process loop; in-process runs; the proxy's
     "netem.control"),                                 # loop, and its control plane's client (teleop netem)
    ("teleop.studies",),                               # parameter studies over the runners
    ("teleop.trials",),                                # trials with people: conditions, their order, the table
    ("leader_site.__main__", "follower_site.__main__", "netem.__main__"),
    ("teleop.apps",),                                  # cli, launch, bench, health
)
LEVEL = {layer: k for k, layers in enumerate(LEVELS) for layer in layers}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _imports(module: str, path: Path) -> list[tuple[int, str]]:
    """(line, imported project module) for every import statement in the file, at any depth."""
    found = []
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([node.module] if node.module else []))
            # `from a.b import c` imports the module a.b.c when there is one, else a name of a.b
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        found += [(node.lineno, t) for t in targets if t.split(".")[0] in PACKAGES]
    return sorted(found)


def _layer(module: str) -> str | None:
    matches = [layer for layer in LEVEL if module == layer or module.startswith(layer + ".")]
    return max(matches, key=len) if matches else None


def test_every_module_has_a_layer():
    orphans = [m for m in MODULES if m != "teleop" and _layer(m) is None]
    assert not orphans, f"modules in no layer (add them to LEVELS in {__file__}): {orphans}"
    assert _imports("teleop", MODULES["teleop"]) == [], "the root package imports nothing"


def test_every_import_points_down_or_stays_in_its_layer():
    bad = []
    for module, path in MODULES.items():
        for line, target in _imports(module, path):
            src, dst = _layer(module), _layer(target)
            if src is None:
                continue   # test_every_module_has_a_layer names it
            if dst is None or (src != dst and LEVEL[dst] >= LEVEL[src]):
                bad.append(f"{path.relative_to(ROOT)}:{line} {module} ({src}) imports {target} ({dst})")
    assert not bad, "imports that point up or sideways:\n" + "\n".join(bad)


def test_the_table_keeps_the_one_way_rules():
    """The rules LEVELS must keep, whatever else is edited in it."""
    below = {layer: {other for other in LEVEL if LEVEL[other] < LEVEL[layer]} for layer in LEVEL}
    # Nothing below the applications imports them: they are the top level, alone.
    assert LEVELS[-1] == ("teleop.apps",)
    # The errors import nothing of the project (every module may raise them); the numeric kernels
    # nothing but themselves and the errors.
    assert LEVELS[0] == ("teleop.errors",) and LEVELS[1] == ("teleop.kernels",)
    # The site packages and netem never import the applications, the site loop or the runners;
    # only their `__main__` entry points run a process (`python -m leader_site` runs teleop.site).
    for layer in ("leader_site", "follower_site", "netem", "netem.proxy", "netem.serve", "netem.control"):
        assert not below[layer] & {"teleop.apps", "teleop.site", "teleop.runners"}, layer
    for entry in ("leader_site.__main__", "follower_site.__main__", "netem.__main__"):
        assert "teleop.apps" not in below[entry], entry


def test_no_import_cycles_between_modules():
    """One way at the finest grain too: the module import graph (in-function imports included) has
    no cycle, so no module needs a deferred import to break one."""
    graph = defaultdict(set)
    for module, path in MODULES.items():
        graph[module] |= {t for _, t in _imports(module, path) if t != module}
    state: dict[str, int] = {}   # 1: on the current path, 2: done
    cycles = []

    def visit(m, trail):
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(trail[trail.index(n):] + [n])
            elif n not in state:
                visit(n, trail + [n])
        state[m] = 2

    for m in sorted(MODULES):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_reader_sees_imports_inside_functions(tmp_path):
    """The check reads nested, aliased and relative imports (a hidden upward import is still one)."""
    path = tmp_path / "mod.py"
    path.write_text("import numpy\n"
                    "def f():\n"
                    "    from teleop.apps import cli\n"
                    "    import teleop.runners.inprocess as r\n"
                    "class C:\n"
                    "    def g(self):\n"
                    "        from . import loop\n")
    assert _imports("teleop.site.x", path) == [(3, "teleop.apps.cli"), (4, "teleop.runners.inprocess"),
                                               (7, "teleop.site.loop")]
