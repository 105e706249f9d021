"""Command-line interface: a thin layer over :mod:`mcdesign.api`.

``mcdesign analyze | sweep | plot | simulate | optimize | config show | config schema``; every command that
takes a config also takes ``--set dotted.key=value`` (repeatable). Exit codes: 0 success (a design without hover
is a result, not an error), 2 bad input (one line naming the field), 1 an internal error (one line; ``-v``
shows the traceback), 130, 143 or 129 ended by SIGINT, SIGTERM or SIGHUP (``128 + signal``; a sweep keeps its
completed chunks and releases its lock, see :mod:`mcdesign.interrupts`). ``-v``/``-q`` go before or after the
command.

JAX, the models and the API load when a command runs (imports inside the command functions), so that
``--version`` and ``--help`` answer without them.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import sys
import traceback
from pathlib import Path

import yaml

from . import interrupts
from .version import __version__

__all__ = ["main", "build_parser"]


def cmd_analyze(args) -> int:
    from . import api
    from .metrics import to_jsonable
    from .registry import spec_of

    cfg = api.load_config(args.config, args.set)
    spec = spec_of(cfg)
    out = api.analyze(cfg)
    if args.json:
        print(json.dumps(to_jsonable(out)))
    else:
        print(spec.format_report(out) if spec.format_report else json.dumps(to_jsonable(out), indent=1))
    return 0


_DISTRIBUTED = False  # whether this process asked for JAX's multi-controller runtime (see entry)


def init_distributed(args) -> None:
    """Start JAX's multi-controller runtime for ``mcdesign sweep`` (one process per host or per GPU).

    ``--distributed`` alone lets JAX auto-detect the cluster (SLURM, ...); ``--coordinator HOST:PORT
    --num-processes N --process-id I`` starts it explicitly. On CPU-only machines the processes use gloo
    collectives for their barriers.
    """
    global _DISTRIBUTED
    if not (args.distributed or args.num_processes or args.coordinator or args.process_id):
        return
    check_distributed_args(args)
    _DISTRIBUTED = True
    import jax

    from .config import ConfigError

    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, KeyError, ValueError):  # a JAX without the option keeps its default
        pass
    kw = {}
    if args.coordinator:
        kw = {"coordinator_address": args.coordinator, "num_processes": args.num_processes,
              "process_id": args.process_id}
    try:
        jax.distributed.initialize(**kw)
    except (RuntimeError, ValueError) as e:  # jax raises these for a cluster it cannot find or join
        detail = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError("--coordinator" if args.coordinator else "--distributed",
                          f"could not start jax.distributed ({detail})") from None


def check_distributed_args(args) -> None:
    """Refuse ``--coordinator HOST:PORT --num-processes N --process-id I`` that cannot name one process of a
    cluster: all three together (or none, for auto-detection), a port in 1-65535, ``N >= 1``, ``0 <= I < N``."""
    from .config import ConfigError

    if args.coordinator is None:
        if args.num_processes or args.process_id:
            raise ConfigError("--coordinator", "--num-processes and --process-id need --coordinator HOST:PORT")
        return
    host, colon, port = args.coordinator.rpartition(":")
    if not colon or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError("--coordinator", f"must be HOST:PORT with a port in 1-65535, got {args.coordinator!r}")
    if args.num_processes < 1:
        raise ConfigError("--num-processes", f"must be at least 1 with --coordinator, got {args.num_processes}")
    if not 0 <= args.process_id < args.num_processes:
        raise ConfigError("--process-id", f"must be in 0..{args.num_processes - 1} (--num-processes "
                          f"{args.num_processes}), got {args.process_id}")


def cmd_sweep(args) -> int:
    from . import api
    from .timing import Timer, process_age_s

    timer = Timer()
    # interpreter start, imports and the JAX backend start
    timer.sections["startup"] = {"wall_s": process_age_s(), "compile_s": 0.0}
    api.sweep(args.config, out=args.out, overrides=args.set, resume=not args.restart, record=args.record, timer=timer,
              per_vehicle=args.per_vehicle, force=args.force, break_lock=args.break_lock, command=args.invocation)
    print(f"results: {Path(args.out) / 'results.nc'}")
    return 0


def cmd_plot(args) -> int:
    from . import api

    for p in api.plot(args.dir, x=args.x, y=args.y, facet=args.facet):
        print(p)
    return 0


def cmd_simulate(args) -> int:
    from . import api
    from .metrics import to_jsonable

    summary = api.simulate(args.config, out=args.out, overrides=args.set)
    print(json.dumps(to_jsonable(summary), indent=1))
    return 0


def cmd_optimize(args) -> int:
    from . import api
    from .metrics import to_jsonable

    summary = api.optimize(args.config, out=args.out, overrides=args.set)
    print(json.dumps(to_jsonable({k: summary[k] for k in ("best", "best_loss", "evaluations", "comparison")
                                  if k in summary})))
    return 0


def cmd_config_show(args) -> int:
    from . import api

    print(yaml.safe_dump(api.load_config(args.config, args.set).to_dict(), sort_keys=False), end="")
    return 0


def cmd_config_schema(args) -> int:
    from .registry import model_spec

    print(json.dumps(model_spec(args.model).schema.model_json_schema(), indent=1))
    return 0


def _with_set(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (dotted key, YAML value); repeatable")


def verbosity_options(default) -> argparse.ArgumentParser:
    """The parent parser of ``-v``/``-q``. The top-level parser takes it with ``default=False``, every command
    with ``argparse.SUPPRESS``, so that a command's defaults do not overwrite a flag given before the command."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("-v", "--verbose", action="store_true", default=default,
                   help="more messages, and tracebacks of internal errors")
    p.add_argument("-q", "--quiet", action="store_true", default=default, help="only warnings and errors")
    return p


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mcdesign", description=__doc__.splitlines()[0],
                                 parents=[verbosity_options(False)])
    ap.add_argument("--version", action="version", version=f"mcdesign {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    command = [verbosity_options(argparse.SUPPRESS)]
    a = sub.add_parser("analyze", parents=command,
                       help="one design: hover, linear model, controllability, LQR, saturation")
    a.add_argument("config")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    _with_set(a)
    a.set_defaults(func=cmd_analyze)
    s = sub.add_parser("sweep", parents=command, help="evaluate the config's grid; writes DIR/results.nc and figures")
    s.add_argument("config")
    s.add_argument("--out", required=True)
    s.add_argument("--resume", action="store_true",
                   help="continue from the checkpoints in --out (the default: rerunning always continues)")
    s.add_argument("--restart", action="store_true",
                   help="discard the checkpoints, results and figures in --out (those of another config too)")
    s.add_argument("--break-lock", action="store_true",
                   help="remove the lock of --out left by a sweep that no longer runs (e.g. on another host)")
    s.add_argument("--record", type=int, default=0, help="replay and record the first N vehicles of one cell (docs/results.md)")
    s.add_argument("--force", action="store_true",
                   help="run beyond the sanity limits on cells, vehicle-steps and steps per vehicle (a deliberately "
                        "large sweep)")
    s.add_argument("--per-vehicle", action="store_true",
                   help="keep each Monte Carlo vehicle's final distance, failure and perturbation draws")
    s.add_argument("--distributed", action="store_true", help="jax.distributed.initialize() (auto-detects SLURM)")
    s.add_argument("--coordinator", help="HOST:PORT of process 0 for jax.distributed")
    s.add_argument("--num-processes", type=int, default=0)
    s.add_argument("--process-id", type=int, default=0)
    _with_set(s)
    s.set_defaults(func=cmd_sweep)
    p = sub.add_parser("plot", parents=command, help="redraw the figures of a results folder")
    p.add_argument("dir")
    p.add_argument("--x", help="dim on the horizontal axis (N-D results)")
    p.add_argument("--y", help="dim on the vertical axis")
    p.add_argument("--facet", help="one panel per value of this dim")
    p.set_defaults(func=cmd_plot)
    m = sub.add_parser("simulate", parents=command,
                       help="closed-loop scenarios of one design (time histories + summary)")
    m.add_argument("config")
    m.add_argument("--out", required=True)
    _with_set(m)
    m.set_defaults(func=cmd_simulate)
    o = sub.add_parser("optimize", parents=command,
                       help="gradient-based design optimization (optax) of the variables in optimize:")
    o.add_argument("config")
    o.add_argument("--out", required=True)
    _with_set(o)
    o.set_defaults(func=cmd_optimize)
    c = sub.add_parser("config", parents=command, help="show a resolved config or a model's schema")
    csub = c.add_subparsers(dest="config_command", required=True)
    cs = csub.add_parser("show", parents=command, help="print the config with every default filled in (YAML)")
    cs.add_argument("config")
    _with_set(cs)
    cs.set_defaults(func=cmd_config_show)
    cc = csub.add_parser("schema", parents=command, help="print a model's config schema (JSON Schema)")
    cc.add_argument("model", help="a model name: monospinner, quadrotor_fritsch, hexarotor_michieletto, multicopter (an "
                    "unknown name is a config error listing the known ones)")
    cc.set_defaults(func=cmd_config_schema)
    return ap


def check_backend() -> None:
    """Start JAX's backend now, so that an unusable platform choice is one clear line, not a traceback later."""
    import jax

    from .config import ConfigError

    try:
        jax.devices()
    except Exception as e:  # noqa: BLE001 - JAX raises RuntimeError or AssertionError here
        chosen = os.environ.get("JAX_PLATFORMS", "")
        detail = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError("JAX_PLATFORMS" if chosen else "jax", f"no usable JAX backend for {chosen or 'this machine'!r} "
                          f"({detail}); unset JAX_PLATFORMS or install the matching jaxlib (e.g. mcdesign[cuda])") from None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)  # --version and --help exit here, before JAX is imported
    if args.command != "config":
        # numpy, JAX and the sweep driver load while the startup handlers are in place (in the command: a signal
        # ends it with one line), not inside an extension module's import, which would report the exception
        # raised there as its own import error
        from . import api  # noqa: F401
    with interrupts.raising_on_signals():
        try:
            rc = _main(args, argv)
            interrupts.check()  # a signal whose exception a library swallowed still ends the run
            return rc
        except KeyboardInterrupt as e:
            signum = e.signum if isinstance(e, interrupts.Interrupted) else interrupts.SIGNALS[0]
            name = "interrupted" if signum == interrupts.SIGNALS[0] else f"terminated by {e}"
            print(f"mcdesign: {name} (completed chunks are checkpointed and the lock released; rerun the same "
                  f"command to continue)", file=sys.stderr)
            return interrupts.exit_code(signum)


def _main(args, argv) -> int:
    args.invocation = "mcdesign " + shlex.join(str(a) for a in (sys.argv[1:] if argv is None else argv))
    from .config import ConfigError, OutputError, ResultsError
    from .logs import configure

    configure(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO)
    try:
        if args.command == "sweep":
            init_distributed(args)  # before anything starts a JAX backend
        if args.command != "config":
            check_backend()
        return args.func(args)
    except ConfigError as e:  # missing or unreadable results, an unusable output folder: no config error
        kind = "error" if isinstance(e, (ResultsError, OutputError)) else "config error"
        print(f"mcdesign: {kind}: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - the one place that turns an internal error into one line
        signum = interrupts.received()
        if signum is not None:  # a library turned the signal's exception into its own error
            raise interrupts.Interrupted(signum) from None
        if args.verbose:
            traceback.print_exc()
        first = str(e).splitlines()[0] if str(e) else ""
        print(f"mcdesign: internal error: {type(e).__name__}: {first} (rerun with -v for the traceback and "
              f"please report it)", file=sys.stderr)
        return 1


def entry() -> None:
    """The ``mcdesign`` command (console script and ``python -m mcdesign``): :func:`main`, then exit with its
    code through ``os._exit`` once the logs and the output are flushed. Every file the command writes is closed
    by then (results, checkpoints and figures are written atomically, the lock is released), so the
    interpreter's finalization only costs time (XLA's and Python's teardown, about a second), and a signal that
    arrived while JAX was still being imported, or while XLA's threads compile, must not reach the finalization
    of those half-started extension modules (which can crash: exit -11 instead of 128 + signal). A process of a
    distributed run leaves normally, so that JAX's runtime says goodbye to its coordinator."""
    try:
        rc = main()
    except SystemExit as e:  # --help, --version, usage errors
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        if e.code is not None and not isinstance(e.code, int):
            print(e.code, file=sys.stderr)
    if _DISTRIBUTED:
        sys.exit(rc)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`| head`) or stream: nothing left to deliver
            pass
    os._exit(rc)


if __name__ == "__main__":
    entry()
