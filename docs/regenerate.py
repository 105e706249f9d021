"""Every number and figure that README.md and docs/ quote, regenerated from runs of the shipped configs.

Three steps:

``python docs/regenerate.py run [NAME ...] [--jobs N] [--runs DIR]``
    runs the shipped configs through the CLI, each into ``DIR/NAME`` (default ``docs/runs``): the results files,
    JSON reports and figures that the docs describe. ``NAME`` picks runs (default: every run of :data:`RUNS`
    marked ``cpu``; ``gpu`` names the GPU-sized ones, ``all`` both). Runs go in parallel, ``--jobs`` at a time.
``python docs/regenerate.py collect [--runs DIR]``
    reads those runs (no JAX), writes ``docs/numbers.json`` (every quoted number as the text the docs show) and
    copies the figures the docs show into ``docs/img``.
``python docs/regenerate.py fill``
    rewrites every marked number of the docs from ``docs/numbers.json``.
``python docs/regenerate.py check``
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
    "sensitivity_axes": _sweep("sensitivity_axes", "--per-vehicle"),
    "sensitivity_maps": _sweep("sensitivity_maps"),
    "sensitivity_rate": _sweep("sensitivity_rate", "--per-vehicle", "--set", "montecarlo.vehicles=1000"),
    "sensitivity_actuator": _sweep("sensitivity_actuator", "--per-vehicle", "--set", "montecarlo.vehicles=1000"),
    "optimize_2d": Run(("optimize", "configs/optimize_2d.yaml", "--out", "{out}")),
    "optimize_4d": Run(("optimize", "configs/optimize_4d.yaml", "--out", "{out}")),
    "reevaluate_4d_principal": _reevaluate("4d", "principal"),
    "reevaluate_4d_entries": _reevaluate("4d", "entries"),
    "reevaluate_2d_principal": _reevaluate("2d", "principal"),
    "quadrotor_sweep": _sweep("quadrotor_sweep"),
    "quadrotor_simulate": Run(("simulate", "configs/quadrotor_simulate.yaml", "--out", "{out}")),
    "hexarotor_tilt": _sweep("hexarotor_tilt"),
    "hexarotor_simulate": Run(("simulate", "configs/hexarotor_simulate.yaml", "--out", "{out}")),
    "fig6_paper": _sweep("fig6_saturation", where="gpu"),
    "fig7_paper": _sweep("fig7_montecarlo", where="gpu"),
}


#: Rough relative lengths of the runs (the longest start first).
LENGTH = {"optimize_4d": 10, "optimize_2d": 6, "sensitivity_inertia": 6, "reevaluate_4d_principal": 5,
          "reevaluate_4d_entries": 5, "reevaluate_2d_principal": 5, "hexarotor_tilt": 5, "sensitivity_rate": 5,
          "sensitivity_actuator": 5, "sensitivity_axes": 4, "hexarotor_simulate": 3, "paper_sweep": 3}


def run_one(name: str, runs: Path, env: dict | None = None, timeout: float | None = None) -> tuple[str, int, float]:
    """Run ``RUNS[name]`` into ``runs/name`` (a fresh folder), stopped after ``timeout`` seconds (exit code -9);
    returns (name, exit code, wall seconds)."""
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
            try:
                rc = subprocess.call(command, cwd=ROOT, env=env, stdout=stdout, stderr=log, timeout=timeout)
            except subprocess.TimeoutExpired:
                rc = -9
        finally:
            if run.stdout:
                stdout.close()
    wall = time.perf_counter() - t0
    (out / "run.json").write_text(json.dumps({"argv": argv, "rc": rc, "wall_s": round(wall, 1)}, indent=1) + "\n")
    return name, rc, wall


def cmd_run(names: list[str], runs: Path, jobs: int, timeout: float | None = None) -> int:
    picked = [n for n, r in RUNS.items()
              if (not names and r.where == "cpu") or "all" in names or n in names or r.where in names]
    unknown = [n for n in names if n not in RUNS and n not in ("all", "cpu", "gpu")]
    if unknown:
        print(f"numbers.py: unknown run {unknown[0]!r} (known: {', '.join(RUNS)})", file=sys.stderr)
        return 2
    # GPU runs one at a time (one device); CPU runs beside them.
    gpu = [n for n in picked if RUNS[n].where == "gpu"]
    cpu = sorted((n for n in picked if RUNS[n].where == "cpu"), key=lambda n: -LENGTH.get(n, 1))
    failed = 0
    with ThreadPoolExecutor(max(1, jobs)) as pool:
        futures = [pool.submit(run_one, n, runs, None, timeout) for n in cpu]

        def gpu_serial():
            return [run_one(n, runs, None, timeout) for n in gpu]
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


def _results(folder: Path):
    import xarray as xr
    return xr.load_dataset(folder / "results.nc")


def _json(folder: Path, name: str) -> dict:
    return json.loads((folder / name).read_text())


def _vehicles(ds) -> int:
    """The Monte Carlo vehicles per cell of a sweep (its resolved config, ``config_yaml``)."""
    import yaml
    return int(yaml.safe_load(ds.attrs["config_yaml"])["montecarlo"]["vehicles"])


def _dim(ds, path: str) -> str:
    """The dimension of a ``grid:`` axis over the config path ``path`` (its name, CF-safe or dotted)."""
    for d in ds.dims:
        if d in (path, path.replace(".", "_")) or ds[d].attrs.get("config_path") == path:
            return d
    raise KeyError(f"no dimension for {path} in {list(ds.dims)}")


def _counts(da) -> "np.ndarray":
    """A count variable as floats with NaN where no Monte Carlo ran (missing values, or the -1 marker)."""
    import numpy as np
    a = np.asarray(da.values, dtype=float)
    return np.where(a < 0, np.nan, a)


def _g(x: float, digits: int = 2) -> str:
    """``x`` with ``digits`` significant digits in the docs' style (2.2e-4, 0.058, 4e-5)."""
    if x == 0:
        return "0"
    e = math.floor(math.log10(abs(x)))
    if -3 <= e < 4:
        return f"{x:.{max(0, digits - 1 - e)}f}"
    m = f"{x / 10 ** e:.{digits - 1}f}".rstrip("0").rstrip(".")
    return f"{m}e{e}"


def _pct(x: float, digits: int = 1) -> str:
    return f"{100 * x:.{digits}f}"


def _ci(failures: int, n: int) -> str:
    """The 95 % Clopper-Pearson interval of ``failures`` of ``n`` as "a-b %" with whole percents."""
    from mcdesign.binomial import clopper_pearson
    lo, hi = clopper_pearson(failures, n)
    return f"{100 * float(lo):.0f}-{100 * float(hi):.0f} %"


def _fisher(a: int, b: int, n: int) -> str:
    from mcdesign.binomial import fisher_exact
    return _g(fisher_exact([[a, n - a], [b, n - b]])[1], 1)


@extractor("paper_analyze")
def _paper_analyze(folder: Path) -> dict[str, str]:
    r = _json(folder, "analyze.json")
    h, eq, sat = r["hover"], r["equilibrium"], r["saturation"]
    w = h["omega_bar_BE_B"]
    return {
        "omega_bar": "({:.4f}, {:.4f}, {:.4f})".format(*w),
        "f_bar": f"{h['f_bar']:.4f}",
        "thrust_percent": _pct(h["thrust_fraction_of_max"]),
        "s_bar_x": f"{eq['s_bar_C'][0]:.5f}",
        "v_bar_y": f"{eq['v_bar_C'][1]:.4f}",
        "p_sat": _g(10 ** sat["log10_p_sat"]),
        "std_u": f"{sat['std_u']:.4f}",
    }


@extractor("default")
def _default(folder: Path) -> dict[str, str]:
    import numpy as np
    ds = _results(folder)
    f = _counts(ds["failures"])
    cx, cy = ds.attrs["chosen_x"], ds.attrs["chosen_y"]
    chosen = _counts(ds["failures"].sel(x=cx, y=cy, method="nearest"))
    n = _vehicles(ds)
    out = {"failures_total": f"{int(np.nansum(f))}", "failures_mean": f"{np.nanmean(f):.2f}",
           "mc_cells": f"{int(np.isfinite(f).sum())}", "chosen_failures": f"{int(chosen)}"}
    if n:
        out["vehicles"] = f"{n}"
    return out


def _key(value) -> str:
    """A grid value as a part of a key: 0.03 -> "0.03", 250.0 -> "250", "entries" -> "entries"."""
    if isinstance(value, str):
        return value
    return f"{float(value):g}"


def _one_cell(da):
    """The value of a 1-cell design block (squeezes the y and x dims)."""
    return da.squeeze([d for d in ("y", "x") if d in da.dims])


@extractor("paper_sweep")
def _paper_sweep(folder: Path) -> dict[str, str]:
    ds = _results(folder)
    n = _vehicles(ds)
    f = int(_counts(_one_cell(ds["failures"])).item())
    return {"failures": f"{f}", "vehicles": f"{n}", "interval": _ci(f, n),
            "p_sat": _g(10 ** float(_one_cell(ds["log10_p_sat"]).item()))}


@extractor("sensitivity_inertia")
def _sensitivity_inertia(folder: Path) -> dict[str, str]:
    ds = _results(folder)
    n = _vehicles(ds)
    dm, da = _dim(ds, "montecarlo.perturbation.inertia_model"), _dim(ds, "montecarlo.perturbation.inertia")
    out = {"vehicles": f"{n}"}
    fails = {}
    for m in ds[dm].values:
        for a in ds[da].values:
            cell = {dm: m, da: a}
            f = int(_counts(_one_cell(ds["failures"].sel(cell))).item())
            fails[str(m), float(a)] = f
            out[f"{m}.{_key(a)}"] = f"{f}"
            out[f"{m}.{_key(a)}.interval"] = _ci(f, n)
            if str(m) == "entries":
                out[f"entries.{_key(a)}.nonphysical"] = f"{int(_one_cell(ds['inertia_draws_nonphysical'].sel(cell)).item())}"
    for a in ds[da].values:
        if ("entries", float(a)) in fails and ("principal", float(a)) in fails:
            out[f"fisher.{_key(a)}"] = _fisher(fails["entries", float(a)], fails["principal", float(a)], n)
    return out


@extractor("sensitivity_axes")
def _sensitivity_axes(folder: Path) -> dict[str, str]:
    ds = _results(folder)
    out = _paired(ds, "montecarlo.perturbation.inertia_axes_deg")
    n = int(out["vehicles"])
    d = _dim(ds, "montecarlo.perturbation.inertia_axes_deg")
    values = [float(v) for v in ds[d].values]
    first, second = out[_key(values[0])], out[_key(values[1])]
    out["fisher_first_two"] = _fisher(int(second), int(first), n)
    return out


@extractor("sensitivity_maps")
def _sensitivity_maps(folder: Path) -> dict[str, str]:
    import numpy as np
    ds = _results(folder)
    n = _vehicles(ds)
    dm = _dim(ds, "montecarlo.perturbation.inertia_model")
    out = {"vehicles": f"{n}"}
    for m in ds[dm].values:
        f = _counts(ds["failures"].sel({dm: m}))
        near = _counts(ds["failures"].sel({dm: m}).sel(x=-0.32, y=-0.06))
        out[f"{m}.near_chosen"] = f"{int(near)}"
        out[f"{m}.failures_total"] = f"{int(np.nansum(f))}"
        out[f"{m}.mc_cells"] = f"{int(np.isfinite(f).sum())}"
        out[f"{m}.vehicles_total"] = f"{int(np.isfinite(f).sum()) * n}"
    return out


def _paired(ds, path: str) -> dict[str, str]:
    """Failures per grid point of a 1-cell design, with the per-vehicle pairing: the vehicles that fail at every
    point, at some point, and Fisher's test of the two extreme points."""
    import numpy as np
    n = _vehicles(ds)
    d = _dim(ds, path)
    out = {"vehicles": f"{n}"}
    failed = np.asarray(_one_cell(ds["failed"]).transpose(d, "vehicle").values, dtype=bool)
    counts = failed.sum(axis=1)
    for value, f in zip(ds[d].values, counts):
        out[f"{_key(value)}"] = f"{int(f)}"
        out[f"{_key(value)}.interval"] = _ci(int(f), n)
        if "saturated_fraction" in ds:
            sat = float(_one_cell(ds["saturated_fraction"].sel({d: value})).item())
            out[f"{_key(value)}.saturated_percent"] = _pct(sat)
    out["fail_everywhere"] = f"{int(failed.all(axis=0).sum())}"
    out["fail_somewhere"] = f"{int(failed.any(axis=0).sum())}"
    out["fisher_extremes"] = _fisher(int(counts.max()), int(counts.min()), n)
    return out


@extractor("sensitivity_rate")
def _sensitivity_rate(folder: Path) -> dict[str, str]:
    return _paired(_results(folder), "control.rate_hz")


@extractor("sensitivity_actuator")
def _sensitivity_actuator(folder: Path) -> dict[str, str]:
    return _paired(_results(folder), "noise.actuator")


def _comparison(folder: Path) -> dict[str, str]:
    c = _json(folder, "comparison.json")
    n = int(c["vehicles"]) if "vehicles" in c else None
    out = {}
    for name in ("best", "reference"):
        d = c[name]
        out[f"{name}.failures"] = f"{int(d['failures'])}"
        lo, hi = d["interval"]
        out[f"{name}.interval"] = f"{100 * lo:.1f}-{100 * hi:.1f} %"
    out["p_value"] = _g(c["test"]["p_value"], 1)
    out["verdict"] = c["test"]["verdict"]
    if n:
        out["vehicles"] = f"{n}"
    return out


for _name in ("reevaluate_4d_principal", "reevaluate_4d_entries", "reevaluate_2d_principal"):
    extractor(_name)(_comparison)


def _summarized(fn):
    """An extractor of a run whose results file is too large to commit: computed from ``results.nc`` when it is
    there (and kept in ``summary.json``), else read from ``summary.json``."""
    def extract(folder: Path, write: bool = False) -> dict[str, str]:
        if (folder / "results.nc").is_file():
            numbers = fn(_results(folder))
            if write:
                (folder / "summary.json").write_text(json.dumps(numbers, indent=1) + "\n")
            return numbers
        return _json(folder, "summary.json")
    extract.summarized = True
    extract.__doc__ = fn.__doc__
    return extract


def _at(da, x: float, y: float) -> float:
    return float(da.sel(x=x, y=y, method="nearest").item())


@extractor("fig6_paper")
@_summarized
def _fig6_paper(ds) -> dict[str, str]:
    import numpy as np
    lp = ds["log10_p_sat"]
    hover = np.asarray(ds["hover_ok"].values, dtype=bool)
    i = int(np.nanargmin(lp.values))
    iy, ix = np.unravel_index(i, lp.shape)
    cx, cy = ds.attrs["chosen_x"], ds.attrs["chosen_y"]
    return {"cells": f"{hover.size:,}", "hover_cells": f"{int(hover.sum()):,}",
            "chosen_log10_p": f"{_at(lp, cx, cy):.2f}", "min_log10_p": f"{float(lp.values[iy, ix]):.3f}",
            "min_at": f"({float(ds.x[ix]):.3f}, {float(ds.y[iy]):.3f})"}


@extractor("fig7_paper")
@_summarized
def _fig7_paper(ds) -> dict[str, str]:
    import numpy as np
    n = _vehicles(ds)
    f = _counts(ds["failures"])
    ok = np.isfinite(f)
    cx, cy = ds.attrs["chosen_x"], ds.attrs["chosen_y"]
    return {"mc_cells": f"{int(ok.sum())}", "vehicles": f"{n}", "best": f"{int(np.nanmin(f))}",
            "chosen": f"{int(_at(ds['failures'], cx, cy))}", "median": f"{np.nanmedian(f):.0f}",
            "all_fail_cells": f"{int((f[ok] == n).sum())}"}


#: The figures of the docs (``docs/img/NAME``) and the run file each is (``collect`` copies them).
FIGURES = {
    "fig6_saturation_paper_resolution.png": "fig6_paper/fig6_saturation.png",
    "fig7_montecarlo_paper_resolution.png": "fig7_paper/fig7_montecarlo.png",
    "sensitivity_inertia.png": "sensitivity_inertia/grid_failure_fraction.png",
    "sensitivity_axes.png": "sensitivity_axes/grid_failure_fraction.png",
    "sensitivity_maps.png": "sensitivity_maps/grid_failures.png",
    "sensitivity_rate.png": "sensitivity_rate/grid_failure_fraction.png",
    "sensitivity_actuator.png": "sensitivity_actuator/grid_failure_fraction.png",
    "quadrotor_sweep.png": "quadrotor_sweep/quadrotor_sweep.png",
    "hexarotor_tilt_heatmaps.png": "hexarotor_tilt/hexarotor_tilt_heatmaps.png",
}


def copy_figures(runs: Path = RUNS_DIR) -> list[str]:
    """Copy the docs' figures (:data:`FIGURES`) from the runs under ``runs`` into ``docs/img``."""
    copied = []
    for name, source in FIGURES.items():
        if (runs / source).is_file():
            shutil.copyfile(runs / source, DOCS / "img" / name)
            copied.append(name)
    return copied


def collect(runs: Path = RUNS_DIR, write: bool = False) -> dict[str, str]:
    """Every quoted number (a key that the docs mark), from the run folders under ``runs`` (missing runs are
    skipped); ``write`` keeps the summaries of the runs whose results files are not committed."""
    numbers: dict[str, str] = {}
    for name, fn in EXTRACTORS.items():
        folder = runs / name
        if folder.is_dir():
            found = fn(folder, write) if getattr(fn, "summarized", False) else fn(folder)
            for key, text in found.items():
                numbers[f"{name}.{key}"] = text
    quoted = {key for _, key, _ in quotes()}
    return dict(sorted((k, v) for k, v in numbers.items() if k in quoted))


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
        rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
        if key not in numbers:
            problems.append(f"{rel}: quotes unknown number {key!r}")
        elif text != numbers[key]:
            problems.append(f"{rel}: {key} is quoted as {text!r}, the runs give {numbers[key]!r}")
    problems += [f"docs/numbers.json: {key} is quoted nowhere" for key in sorted(set(numbers) - used)]
    return problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="docs/regenerate.py", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("names", nargs="*")
    r.add_argument("--jobs", type=int, default=2)
    r.add_argument("--runs", type=Path, default=RUNS_DIR)
    r.add_argument("--timeout", type=float, default=None, help="seconds after which a run is stopped")
    c = sub.add_parser("collect")
    c.add_argument("--runs", type=Path, default=RUNS_DIR)
    sub.add_parser("check")
    sub.add_parser("fill", help="rewrite every marked number of the docs from docs/numbers.json")
    args = p.parse_args(argv)
    if args.command == "run":
        return cmd_run(args.names, args.runs, args.jobs, args.timeout)
    if args.command == "collect":
        numbers = collect(args.runs, write=True)
        NUMBERS.write_text(json.dumps(numbers, indent=1) + "\n")
        print(f"{len(numbers)} numbers -> {NUMBERS.relative_to(ROOT)}; figures: {', '.join(copy_figures(args.runs))}")
        return 0
    if args.command == "fill":
        numbers = json.loads(NUMBERS.read_text())
        for path in QUOTING:
            text = path.read_text()
            new = MARK.sub(lambda m: f"<!--n:{m.group(1)}-->{numbers.get(m.group(1), m.group(2))}<!--/n-->", text)
            if new != text:
                path.write_text(new)
                print(f"filled {path.relative_to(ROOT)}")
        return 0
    problems = check(json.loads(NUMBERS.read_text()))
    for line in problems:
        print(line)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
