"""Every number and figure that README.md and docs/ quote, regenerated from runs of the shipped configs.

Three steps:

``python docs/numbers.py run [NAME ...] [--jobs N] [--runs DIR]``
    runs the shipped configs through the CLI, each into ``DIR/NAME`` (default ``docs/runs``): the results files,
    JSON reports and figures that the docs describe. ``NAME`` picks runs (default: every run of :data:`RUNS`
    marked ``cpu``; ``gpu`` names the GPU-sized ones, ``all`` both). Runs go in parallel, ``--jobs`` at a time.
``python docs/numbers.py collect [--runs DIR]``
    reads those runs (no JAX), writes ``docs/numbers.json`` (every quoted number as the text the docs show) and
    copies the figures the docs show into ``docs/img``.
``python docs/numbers.py check``
    compares every quoted number in README.md and docs/*.md with ``docs/numbers.json`` (what
    ``tests/test_docs_numbers.py`` does in CI).

A quoted number is marked in the Markdown source as ``<!--n:KEY-->TEXT<!--/n-->`` (the comments do not render):
``check`` fails when TEXT differs from ``numbers.json[KEY]``, when KEY is unknown, or when a key of
``numbers.json`` is quoted nowhere. The small runs are committed under ``docs/runs``; the paper-resolution
Fig. 6 and Fig. 7 runs are GPU jobs whose results files are too large to commit, so their run folder keeps
``summary.json`` (written by ``collect`` from the results file when it is there) and the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, NamedTuple

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
RUNS_DIR = DOCS / "runs"
NUMBERS = DOCS / "numbers.json"
QUOTING = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
MARK = re.compile(r"<!--n:([A-Za-z0-9_.]+)-->(.*?)<!--/n-->", re.S)


class Run(NamedTuple):
    """One run: the CLI arguments (``{out}`` is the run's folder; a first argument ending in ``.py`` is a script
    of the repository run instead of the CLI) and where it belongs (``cpu`` or ``gpu``)."""
    argv: tuple[str, ...]
    where: str = "cpu"
    stdout: str | None = None  # file in the run folder that receives the command's standard output


def _reevaluate(which: str, model: str) -> Run:
    return Run(("benchmarks/reevaluate_optima.py", "2000", which,
                f"optimize.montecarlo.perturbation.inertia_model={model}"), stdout="comparison.json")


def _sweep(config: str, *extra: str, where: str = "cpu") -> Run:
    return Run(("sweep", f"configs/{config}.yaml", "--out", "{out}", *extra), where)


RUNS: dict[str, Run] = {
    "paper_analyze": Run(("analyze", "configs/monospinner_paper.yaml", "--json"), stdout="analyze.json"),
    "default": _sweep("default"),
    "paper_sweep": _sweep("monospinner_paper", "--set", "montecarlo.vehicles=200"),
    "sensitivity_inertia": _sweep("sensitivity_inertia", "--per-vehicle"),
    "sensitivity_maps": _sweep("sensitivity_maps"),
    "sensitivity_rate": _sweep("sensitivity_rate", "--per-vehicle", "--set", "montecarlo.vehicles=1000"),
    "sensitivity_actuator": _sweep("sensitivity_actuator", "--per-vehicle", "--set", "montecarlo.vehicles=1000"),
    "optimize_2d": Run(("optimize", "configs/optimize_2d.yaml", "--out", "{out}")),
    "optimize_4d": Run(("optimize", "configs/optimize_4d.yaml", "--out", "{out}")),
    "reevaluate_4d_principal": _reevaluate("4d", "principal"),
    "reevaluate_4d_entries": _reevaluate("4d", "entries"),
    "reevaluate_2d_principal": _reevaluate("2d", "principal"),
    "fig6_paper": _sweep("fig6_saturation", where="gpu"),
    "fig7_paper": _sweep("fig7_montecarlo", where="gpu"),
}


def run_one(name: str, runs: Path, env: dict | None = None) -> tuple[str, int, float]:
    """Run ``RUNS[name]`` into ``runs/name`` (a fresh folder); returns (name, exit code, wall seconds)."""
    run = RUNS[name]
    out = runs / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    argv = [a.replace("{out}", str(out)) for a in run.argv]
    env = dict(os.environ if env is None else env)
    if run.where == "cpu":
        env.setdefault("JAX_PLATFORMS", "cpu")
    t0 = time.perf_counter()
    with open(out / "command.log", "w") as log:
        stdout = open(out / run.stdout, "w") if run.stdout else log
        try:
            command = [sys.executable, *argv] if argv[0].endswith(".py") else \
                [sys.executable, "-m", "mcdesign", "-q", *argv]
            rc = subprocess.call(command, cwd=ROOT, env=env, stdout=stdout, stderr=log)
        finally:
            if run.stdout:
                stdout.close()
    wall = time.perf_counter() - t0
    (out / "run.json").write_text(json.dumps({"argv": argv, "rc": rc, "wall_s": round(wall, 1)}, indent=1) + "\n")
    return name, rc, wall


def cmd_run(names: list[str], runs: Path, jobs: int) -> int:
    picked = [n for n, r in RUNS.items()
              if (not names and r.where == "cpu") or "all" in names or n in names or r.where in names]
    unknown = [n for n in names if n not in RUNS and n not in ("all", "cpu", "gpu")]
    if unknown:
        print(f"numbers.py: unknown run {unknown[0]!r} (known: {', '.join(RUNS)})", file=sys.stderr)
        return 2
    # GPU runs one at a time (one device); CPU runs beside them.
    gpu = [n for n in picked if RUNS[n].where == "gpu"]
    cpu = [n for n in picked if RUNS[n].where == "cpu"]
    failed = 0
    with ThreadPoolExecutor(max(1, jobs)) as pool:
        futures = [pool.submit(run_one, n, runs) for n in cpu]

        def gpu_serial():
            return [run_one(n, runs) for n in gpu]
        gpu_future = pool.submit(gpu_serial) if gpu else None
        results = [f.result() for f in futures] + (gpu_future.result() if gpu_future else [])
    for name, rc, wall in results:
        print(f"{name:24s} rc={rc} {wall:7.1f} s", flush=True)
        failed += rc != 0
    return 1 if failed else 0


# --------------------------------------------------------------------------------------------------- collect
#: The extractors: each reads one run folder and returns {key: text as quoted}.
EXTRACTORS: dict[str, Callable[[Path], dict[str, str]]] = {}


def extractor(name: str):
    def register(fn):
        EXTRACTORS[name] = fn
        return fn
    return register


def collect(runs: Path = RUNS_DIR) -> dict[str, str]:
    """Every quoted number, from the run folders under ``runs`` (missing runs are skipped)."""
    numbers: dict[str, str] = {}
    for name, fn in EXTRACTORS.items():
        folder = runs / name
        if folder.is_dir():
            for key, text in fn(folder).items():
                numbers[f"{name}.{key}"] = text
    return dict(sorted(numbers.items()))


def quotes(paths=QUOTING) -> list[tuple[Path, str, str]]:
    """Every marked number in ``paths``: (file, key, quoted text)."""
    found = []
    for path in paths:
        for m in MARK.finditer(path.read_text()):
            found.append((path, m.group(1), m.group(2)))
    return found


def check(numbers: dict[str, str], paths=QUOTING) -> list[str]:
    """The mismatches between the docs' marked numbers and ``numbers`` (empty when they agree)."""
    problems, used = [], set()
    for path, key, text in quotes(paths):
        used.add(key)
        rel = path.relative_to(ROOT)
        if key not in numbers:
            problems.append(f"{rel}: quotes unknown number {key!r}")
        elif text != numbers[key]:
            problems.append(f"{rel}: {key} is quoted as {text!r}, the runs give {numbers[key]!r}")
    problems += [f"docs/numbers.json: {key} is quoted nowhere" for key in sorted(set(numbers) - used)]
    return problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="docs/numbers.py", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("names", nargs="*")
    r.add_argument("--jobs", type=int, default=2)
    r.add_argument("--runs", type=Path, default=RUNS_DIR)
    c = sub.add_parser("collect")
    c.add_argument("--runs", type=Path, default=RUNS_DIR)
    sub.add_parser("check")
    args = p.parse_args(argv)
    if args.command == "run":
        return cmd_run(args.names, args.runs, args.jobs)
    if args.command == "collect":
        numbers = collect(args.runs)
        NUMBERS.write_text(json.dumps(numbers, indent=1) + "\n")
        print(f"{len(numbers)} numbers -> {NUMBERS.relative_to(ROOT)}")
        return 0
    problems = check(json.loads(NUMBERS.read_text()))
    for line in problems:
        print(line)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
