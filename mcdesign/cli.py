"""Command-line interface: ``mcdesign analyze | sweep | plot | simulate``.

Exit codes: 0 success (a design without hover is a result, not an error), 2 malformed config or arguments
(one line naming the field), 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from .config import ConfigError, load_yaml

OTHER_MODELS = {"quadrotor_fritsch": "mcdesign.studies.quadrotor", "hexarotor_michieletto": "mcdesign.studies.hexarotor"}


def _model(cfg: dict) -> str:
    m = cfg.get("model", "monospinner")
    if m != "monospinner" and m not in OTHER_MODELS:
        raise ConfigError("model", f"unknown model {m!r} (known: monospinner, {', '.join(OTHER_MODELS)})")
    return m


def _study(cfg: dict):
    return importlib.import_module(OTHER_MODELS[_model(cfg)])


def cmd_analyze(args) -> int:
    from .monospinner.analyze import analyze_config

    cfg = load_yaml(args.config)
    if _model(cfg) != "monospinner":
        raise ConfigError("model", "analyze is for the Monospinner; use simulate/sweep for other models")
    out = analyze_config(cfg)
    if args.json:
        print(json.dumps(out))
    else:
        from .monospinner.analyze import format_report

        print(format_report(out))
    return 0


def init_distributed(args) -> None:
    """Start JAX's multi-controller runtime for ``mcdesign sweep`` (one process per host or per GPU).

    ``--distributed`` alone lets JAX auto-detect the cluster (SLURM, ...); ``--coordinator HOST:PORT
    --num-processes N --process-id I`` starts it explicitly. On CPU-only machines the processes use gloo
    collectives for their barriers.
    """
    import jax

    if not (args.distributed or args.num_processes):
        return
    # gloo for CPU barriers/collectives (only affects the CPU backend; set before any backend starts)
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except Exception:  # noqa: BLE001 - a JAX without the option keeps its default
        pass
    kw = {}
    if args.coordinator:
        kw = {"coordinator_address": args.coordinator, "num_processes": args.num_processes,
              "process_id": args.process_id}
    jax.distributed.initialize(**kw)


def cmd_sweep(args) -> int:
    cfg = load_yaml(args.config)
    init_distributed(args)
    if _model(cfg) == "monospinner":
        from .monospinner.study import run_sweep

        path = run_sweep(cfg, Path(args.out), resume=args.resume, restart=args.restart, config_path=args.config,
                         record=args.record)
    else:
        mod = _study(cfg)
        mod.validate(cfg)
        path = mod.sweep(cfg, Path(args.out), resume=args.resume)
    print(f"results: {path}")
    return 0


def cmd_plot(args) -> int:
    from .monospinner.plots import plot_results

    for p in plot_results(Path(args.dir)):
        print(p)
    return 0


def cmd_simulate(args) -> int:
    cfg = load_yaml(args.config)
    if _model(cfg) == "monospinner":
        from .monospinner.analyze import simulate_config

        summary = simulate_config(cfg, Path(args.out))
    else:
        mod = _study(cfg)
        mod.validate(cfg)
        summary = mod.simulate(cfg, Path(args.out))
    print(json.dumps(summary, indent=1, default=str))
    return 0


def cmd_optimize(args) -> int:
    from .monospinner.optimize import run_optimize

    summary = run_optimize(load_yaml(args.config), Path(args.out))
    print(json.dumps({k: summary[k] for k in ("best", "best_loss", "evaluations") if k in summary}, default=str))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mcdesign", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    a = sub.add_parser("analyze", help="hover, linear model, controllability, LQR (and saturation) of one design")
    a.add_argument("config")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=cmd_analyze)
    s = sub.add_parser("sweep", help="evaluate a grid of designs; writes DIR/results.nc and heatmaps")
    s.add_argument("config")
    s.add_argument("--out", required=True)
    s.add_argument("--resume", action="store_true", help="continue from the checkpoints in --out")
    s.add_argument("--record", type=int, default=0, help="keep N Monte Carlo trajectories of the chosen design")
    s.add_argument("--restart", action="store_true", help="discard existing checkpoints in --out")
    s.add_argument("--distributed", action="store_true", help="jax.distributed.initialize() (auto-detects SLURM)")
    s.add_argument("--coordinator", help="HOST:PORT of process 0 for jax.distributed")
    s.add_argument("--num-processes", type=int, default=0)
    s.add_argument("--process-id", type=int, default=0)
    s.set_defaults(func=cmd_sweep)
    p = sub.add_parser("plot", help="draw the heatmaps of a results folder")
    p.add_argument("dir")
    p.set_defaults(func=cmd_plot)
    m = sub.add_parser("simulate", help="closed-loop scenarios of one design (time histories)")
    m.add_argument("config")
    m.add_argument("--out", required=True)
    m.set_defaults(func=cmd_simulate)
    o = sub.add_parser("optimize", help="gradient-based design optimization (optax) of the variables in optimize:")
    o.add_argument("config")
    o.add_argument("--out", required=True)
    o.set_defaults(func=cmd_optimize)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"mcdesign: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mcdesign: interrupted (completed chunks are checkpointed; rerun with --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
