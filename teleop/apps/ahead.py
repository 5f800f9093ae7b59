"""The build of teleop.kernels.aot's module (`python -m teleop.apps.ahead SCENARIO --scheme S ...`,
which `teleop compile` runs once the kernels are in Numba's cache, with TELEOP_AOT=off and under
its lock): a short in-process run of each scheme records the kernels it calls from Python and the
types of their arguments, and numba.pycc compiles each into an export of one extension module,
whose directory then takes the place of the one of before. It runs in a process of its own: it
imports Numba and its ahead-of-time compiler."""

import json
import os
import shutil
import sys
import uuid
from contextlib import contextmanager
from pathlib import Path

from teleop.kernels import aot, jit

WARM_DURATION_S = 2.0   # simulated seconds of each recording run: long enough for messages to arrive, so
                        # that every kernel runs (the link reports of a run of no delivery call fewer)


def record(scenario: Path, overrides: list[str], schemes: list[str]) -> list[tuple]:
    """The kernels a short in-process run of each scheme calls from Python (in one thread and in
    two), each with the arguments of one call per set of argument types: [(kernel, argument types,
    args)]."""
    from teleop.config import scenario as scenario_mod
    from teleop.config import system
    from teleop.runners import inprocess

    sc = scenario_mod.load(scenario, overrides)
    jit.record_calls(True)   # every kernel, even one called before, records its calls from here
    try:
        for scheme in schemes:
            for threads in (1, 2):   # the run in one thread, and the sites in a thread each
                inprocess.forget_networks()
                inprocess.simulate(system.spec(sc, None, scheme, duration_s=WARM_DURATION_S), threads=threads)
    finally:
        calls = jit.record_calls(False)
    seen, out = set(), []
    for k, args in calls:
        types = aot.argument_types(args)
        if types is not None and (k.key, types) not in seen:
            seen.add((k.key, types))
            out.append((k, types, args))
    return out


# The kernel options an export is compiled with as its dispatcher compiles them ("inline" only
# concerns a kernel's callers; "nogil": its wrapper releases the GIL around the call); any other
# option is refused rather than left out.
_AS_FLAGS = {"_nrt": "nrt", "error_model": "error_model", "nogil": "release_gil"}
_IGNORED = {"cache", "inline"}


@contextmanager
def _as_the_jit_compiles(kernels: list):
    """numba.pycc compiles every export with one set of Numba's flags, and for a CPU's name alone
    (the features its model implies, which a virtual machine may not all have): here each export
    with its kernel's own options (KERNEL_OPTIONS and the kernel's: IEEE division; no reference
    counting where the kernel has no runtime), by its call to compile_extra, and for this CPU's
    name and its features as the JIT detects them."""
    from numba.core import codegen
    from numba.pycc import compiler

    options = {}
    for k in kernels:
        merged = {**jit.KERNEL_OPTIONS, **k.options}
        unknown = set(merged) - set(_AS_FLAGS) - _IGNORED
        if unknown:
            raise RuntimeError(f"{k.key}: option(s) {', '.join(sorted(unknown))} not carried into an export")
        options[k.py_func] = {flag: merged[o] for o, flag in _AS_FLAGS.items() if o in merged}
    base = compiler.compile_extra

    def compile_extra(typingctx, targetctx, func, args, return_type, flags, locals, library):
        own = flags.copy()
        for name, value in options[func].items():
            setattr(own, name, value)
        return base(typingctx, targetctx, func, args, return_type, own, locals=locals, library=library)

    features = codegen.AOTCPUCodegen._customize_tm_features
    compiler.compile_extra = compile_extra
    codegen.AOTCPUCodegen._customize_tm_features = lambda self: self._get_host_cpu_features()
    try:
        yield
    finally:
        compiler.compile_extra = base
        codegen.AOTCPUCodegen._customize_tm_features = features


def c_compiler() -> str | None:
    """The C compiler numba.pycc will call ($CC, else cc), if there is one."""
    return shutil.which(os.environ.get("CC", "cc").split()[0])


def build(scenario: Path, overrides: list[str], schemes: list[str]) -> str:
    """Compile the kernels `record` finds into this version's module and manifest, and put the
    directory in place of the one of before (two renames, the old one removed after; a reader
    between them finds no module and uses Numba); returns a line saying what was built."""
    import warnings

    me = aot.host()
    if me is None:
        raise RuntimeError("this platform has no /proc/cpuinfo to key the module by")
    where = aot.where(me)
    calls = record(scenario, overrides, schemes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # numba.pycc's pending deprecation
        from numba.pycc import CC
    where.parent.mkdir(parents=True, exist_ok=True)
    for left in where.parent.glob(f".{where.name}-*"):   # a build or a swap killed half-way
        shutil.rmtree(left, ignore_errors=True)
    token = uuid.uuid4().hex[:12]
    stage = where.with_name(f".{where.name}-{token}")
    stage.mkdir()
    try:
        module = f"{aot.MODULE}_{token}"   # its own name: a reader never pairs it with another manifest
        cc = CC(module)
        cc.output_dir, cc.target_cpu, cc.verbose = str(stage), "host", False
        entries = []
        for i, (k, types, args) in enumerate(calls):
            d = k.dispatcher
            argtypes = tuple(d.typeof_pyval(a) for a in args)
            d.compile(argtypes)   # the overload of exactly these types (a call may have run a converted one)
            cc.export(f"k{i}", d.overloads[argtypes].signature)(k.py_func)
            entries.append({"kernel": k.key, "types": types, "name": f"k{i}"})
        with _as_the_jit_compiles([k for k, _, _ in calls]):
            cc.compile()
        built = [p for p in stage.iterdir() if p.name.startswith(module) and p.suffix in (".so", ".pyd")]
        if len(built) != 1:
            raise RuntimeError(f"numba.pycc left {len(built)} modules in {stage}")
        manifest = {"format": aot.FORMAT, "host": me, "module": module, "file": built[0].name,
                    "schemes": sorted(schemes), "exports": entries}
        (stage / aot.MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        old = where.with_name(f".{where.name}-old-{token}")
        if where.exists():
            where.rename(old)
        stage.rename(where)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return f"{len(entries)} kernels of {', '.join(sorted(schemes))} compiled ahead into {where}"


def main(argv: list[str] | None = None) -> int:
    import argparse

    from teleop.net.flags import add_scheme_arg

    p = argparse.ArgumentParser(prog="python -m teleop.apps.ahead",
                                description="compile the kernels a run calls from Python ahead of time "
                                            "(teleop compile runs it)")
    p.add_argument("scenario", type=Path)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    add_scheme_arg(p, "a scheme to build (repeatable)", dest="schemes", action="append", required=True)
    args = p.parse_args(argv)
    print(build(args.scenario, args.overrides, args.schemes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
