"""Where the wall time of ``mcdesign sweep`` goes outside its compute, at the shapes of the GPU configs.

usage (repo root; the tree measured is the one ``mcdesign`` imports from, so ``PYTHONPATH=OTHER_TREE`` measures
another checkout with this script)::

    python benchmarks/wall_breakdown.py [--cases fig6 fig7] [--runs DIR] [--reuse] [--json FILE]

Cases (``--cases``):

* ``fig6``: ``configs/fig6_saturation.yaml`` as it is (0.001 m, 144,761 cells; its design stage is ~5-10 min of
  compute on 2 CPU cores);
* ``fig7``: ``configs/fig7_montecarlo.yaml`` with :data:`FIG7_SMALL` (the 0.02 m grid and chunking of the paper
  config, 2 vehicles x 0.02 s instead of 200 x 10 s: every part outside the Monte Carlo keeps its shape).

Parts, each printed as a table:

* ``imports``: a fresh interpreter importing, in the CLI's order, what a sweep imports (median of 3
  interpreters; seconds of each step);
* ``run``: ``mcdesign -v sweep CONFIG --out RUNS/CASE`` in a subprocess: its wall and the stage table it prints
  (startup, config, each stage with the compilation inside it, checkpoint writes, gathers, dataset, write,
  plot); ``rest`` is the wall outside the table (interpreter exit);
* ``tail``: the same command into a new folder holding a copy of that run's checkpoints: every stage resumes
  with nothing to compute, so its table is what the run spends outside compute at the run's shape (imports,
  config, listing and gathering checkpoints, dataset, provenance, write, figures);
* ``parts``: in this process, from the run's ``results.nc``: building the provenance, writing the results
  (:func:`mcdesign.results.write_dataset`), and each figure drawn and saved as PNG and as SVG by ``savefig``
  (seconds, bytes), then drawn and saved again by :func:`mcdesign.plots.save_figure` as a sweep does;
* ``transfers`` (``fig7`` only, whose stages are the ``fig6`` ones plus the Monte Carlo): the sweep run in this
  process with its device-to-host transfers counted per timer section (:func:`count_transfers`): on a CPU
  they cost nothing, on a GPU each ``np.asarray`` of a device array waits for one copy.

``--reuse`` skips a case's ``run`` when ``RUNS/CASE/results.nc`` exists (e.g. a run of the tree before a change:
the checkpoints and results do not depend on the code that this script measures, only on the config and the
package version). A cold run needs a fresh ``XDG_CACHE_HOME`` (the persistent caches of :mod:`mcdesign.cache`).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

FIG7_SMALL = ["montecarlo.vehicles=2", "montecarlo.duration_s=0.02"]
"""The ``--set`` overrides of the ``fig7`` case: a Monte Carlo of 2 vehicles x 20 steps per cell."""

CASES = {"fig6": ("configs/fig6_saturation.yaml", []), "fig7": ("configs/fig7_montecarlo.yaml", FIG7_SMALL)}

IMPORT_STEPS = [
    ("interpreter", "pass"),
    ("mcdesign.cli", "import mcdesign.cli"),
    ("jax + backend", "import jax; jax.devices()"),
    ("mcdesign.api", "import mcdesign.api"),
    ("monospinner study", "import mcdesign.monospinner.study"),
    ("xarray + h5netcdf", "import xarray, h5netcdf"),
    ("matplotlib.pyplot", "import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot"),
]

_STAGE_LINE = re.compile(r"^(?:mcdesign: )?\s+(\S+)\s+(-?[\d.]+)\s+(-?[\d.]+)\s*$")


def _python_env() -> dict:
    env = dict(os.environ)
    env.setdefault("PYTHONPATH", str(REPO))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def measure_imports(repeats: int = 3) -> dict[str, float]:
    """Seconds of each of :data:`IMPORT_STEPS` in a fresh interpreter (median over ``repeats``); the
    interpreter's own start is the wall of ``python -c pass``."""
    code = ["import time, json; _t = [time.perf_counter()]"]
    for _, stmt in IMPORT_STEPS[1:]:
        code += [stmt, "_t.append(time.perf_counter())"]
    code.append("print(json.dumps([b - a for a, b in zip(_t, _t[1:])]))")
    rows = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True, env=_python_env())
        start = time.perf_counter() - t0
        out = subprocess.run([sys.executable, "-c", "\n".join(code)], check=True, capture_output=True, text=True,
                             env=_python_env())
        rows.append([start] + json.loads(out.stdout.strip().splitlines()[-1]))
    return {name: statistics.median(r[i] for r in rows) for i, (name, _) in enumerate(IMPORT_STEPS)}


def run_cli(config: str, overrides: list[str], out: Path, log: Path) -> dict:
    """``mcdesign -v sweep config --out out`` in a subprocess: ``{"wall_s", "rc", "stages": {name: (wall,
    compile)}}`` from the stage table it prints."""
    cmd = [sys.executable, "-m", "mcdesign", "-v", "sweep", str(REPO / config), "--out", str(out)]
    for o in overrides:
        cmd += ["--set", o]
    t0 = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=_python_env(), cwd=out.parent).returncode
    wall = time.perf_counter() - t0
    stages, inside = {}, False
    for line in log.read_text().splitlines():
        if "wall time by stage" in line:
            inside, stages = True, {}
            continue
        m = _STAGE_LINE.match(line) if inside else None
        if m:
            stages[m.group(1)] = (float(m.group(2)), float(m.group(3)))
        elif inside:
            inside = False
    return {"command": " ".join(["mcdesign", "-v", "sweep", config, "--out", str(out)]
                                + [f"--set {o}" for o in overrides]),
            "wall_s": wall, "rc": rc, "stages": stages}


def run_tail(config: str, overrides: list[str], source: Path, out: Path, log: Path) -> dict:
    """:func:`run_cli` into ``out`` holding a copy of ``source``'s checkpoints (nothing left to compute)."""
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(source / "checkpoints", out / "checkpoints")
    return run_cli(config, overrides, out, log)


def measure_parts(results: Path, scratch: Path) -> dict[str, tuple[float, int | None]]:
    """``{part: (seconds, bytes or None)}``: provenance, the results write and each figure's drawing, PNG and
    SVG, from the results file ``results`` (figures written into ``scratch``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mcdesign.monospinner import plots
    from mcdesign.plots import save_figure
    from mcdesign.results import read_dataset, write_dataset
    from mcdesign.sweeps import provenance

    ds = read_dataset(results)
    scratch.mkdir(parents=True, exist_ok=True)
    out: dict[str, tuple[float, int | None]] = {}
    t = time.perf_counter()
    provenance("mcdesign sweep")
    out["provenance"] = (time.perf_counter() - t, None)
    t = time.perf_counter()
    write_dataset(ds, scratch / "results.nc")
    out["write results.nc"] = (time.perf_counter() - t, (scratch / "results.nc").stat().st_size)
    figures = [("fig6_saturation", plots.saturation_map, "log10_p_sat"),
               ("fig7_montecarlo", plots.failure_map, "failures")]
    for stem, draw, var in figures:
        if var not in ds:
            continue
        t = time.perf_counter()
        fig = draw(ds)
        out[f"{stem} draw"] = (time.perf_counter() - t, None)
        for ext, dpi in (("png", 150), ("svg", 150)):
            p = scratch / f"{stem}.{ext}"
            t = time.perf_counter()
            fig.savefig(p, dpi=dpi, bbox_inches="tight", pad_inches=0.08)
            out[f"{stem}.{ext}"] = (time.perf_counter() - t, p.stat().st_size)
        plt.close(fig)
        t = time.perf_counter()
        save_figure(draw(ds), scratch / f"{stem}_both", dpi=150)
        out[f"{stem}: draw + save_figure (png and svg, as a sweep does)"] = (time.perf_counter() - t, None)
    return out


def count_transfers(config: str, overrides: list[str], out: Path) -> dict[str, dict[str, int]]:
    """``{section: {"asarray", "device_get", "arrays"}}``: the device-to-host transfers of a sweep run in this
    process, per innermost timer section: ``np.asarray`` calls on a ``jax.Array`` (one waiting transfer each),
    ``jax.device_get`` calls on trees holding ``jax.Array`` leaves (their copies all start, then one wait) and
    the arrays fetched by either. Counted by wrapping ``numpy.asarray`` and ``jax.device_get`` for the run (the
    modules call them as attributes; numpy's own C code is not affected): a measurement device only."""
    import jax
    import numpy

    from mcdesign import api
    from mcdesign.timing import Timer

    counts: dict[str, dict[str, int]] = {}
    names: list[str] = []
    original_section, original_asarray, original_get = Timer.section, numpy.asarray, jax.device_get

    def entry() -> dict[str, int]:
        return counts.setdefault(names[-1] if names else "(outside sections)",
                                 {"asarray": 0, "device_get": 0, "arrays": 0})

    class Named:
        def __init__(self, inner, name):
            self.inner, self.name = inner, name

        def __enter__(self):
            names.append(self.name)
            return self.inner.__enter__()

        def __exit__(self, *exc):
            names.pop()
            return self.inner.__exit__(*exc)

    def section(self, name):
        return Named(original_section(self, name), name)

    def asarray(a, *args, **kw):
        if isinstance(a, jax.Array):
            c = entry()
            c["asarray"] += 1
            c["arrays"] += 1
        return original_asarray(a, *args, **kw)

    def device_get(tree):
        n = sum(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(tree))
        if n:
            c = entry()
            c["device_get"] += 1
            c["arrays"] += n
        return original_get(tree)

    Timer.section, numpy.asarray, jax.device_get = section, asarray, device_get
    try:
        shutil.rmtree(out, ignore_errors=True)
        api.sweep(str(REPO / config), out=out, overrides=overrides, timer=Timer(), progress=False)
    finally:
        Timer.section, numpy.asarray, jax.device_get = original_section, original_asarray, original_get
    return counts


def _fmt_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header)))
             + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _mb(b) -> str:
    return "" if b is None else f"{b / 1e6:.2f} MB"


def stage_rows(res: dict) -> list[list]:
    rows = [[k, f"{w:.2f}", f"{c:.2f}"] for k, (w, c) in res["stages"].items()]
    top = sum(w for k, (w, _) in res["stages"].items() if k not in ("gather", "checkpoint"))
    rows.append(["rest (exit, outside the table)", f"{res['wall_s'] - top:.2f}", ""])
    rows.append([f"**process wall** (rc {res['rc']})", f"**{res['wall_s']:.2f}**", ""])
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--runs", type=Path, default=Path("/tmp/wall_breakdown"), help="folder of the runs' outputs")
    ap.add_argument("--reuse", action="store_true", help="keep an existing RUNS/CASE run instead of running it")
    ap.add_argument("--skip", nargs="*", default=[], choices=["imports", "run", "tail", "parts", "transfers"])
    ap.add_argument("--json", type=Path, help="write every number measured here")
    args = ap.parse_args(argv)
    args.runs.mkdir(parents=True, exist_ok=True)
    import mcdesign

    report: dict = {"tree": str(Path(mcdesign.__file__).parent.parent), "python": sys.executable, "cases": {}}
    print(f"# wall breakdown of {report['tree']} ({time.strftime('%Y-%m-%d %H:%M')})\n")
    if "imports" not in args.skip:
        imp = measure_imports()
        report["imports"] = imp
        print("## imports (fresh interpreter, median of 3)\n")
        print(_fmt_table(["step", "s"], [[k, f"{v:.2f}"] for k, v in imp.items()]
                         + [["**total**", f"**{sum(imp.values()):.2f}**"]]) + "\n", flush=True)
    for case in args.cases:
        config, overrides = CASES[case]
        run_dir = args.runs / case
        rep = report["cases"][case] = {}
        if "run" not in args.skip and not (args.reuse and (run_dir / "results.nc").exists()):
            shutil.rmtree(run_dir, ignore_errors=True)
            run_dir.mkdir(parents=True)
            rep["run"] = run_cli(config, overrides, run_dir, args.runs / f"{case}_run.log")
            print(f"## {case}: run `{rep['run']['command']}`\n")
            print(_fmt_table(["section", "wall s", "of which compile s"], stage_rows(rep["run"])) + "\n", flush=True)
        if "tail" not in args.skip and (run_dir / "checkpoints").exists():
            rep["tail"] = run_tail(config, overrides, run_dir, args.runs / f"{case}_tail",
                                   args.runs / f"{case}_tail.log")
            print(f"## {case}: tail (the same command over a copy of the run's checkpoints)\n")
            print(_fmt_table(["section", "wall s", "of which compile s"], stage_rows(rep["tail"])) + "\n", flush=True)
        if "parts" not in args.skip and (run_dir / "results.nc").exists():
            parts = measure_parts(run_dir / "results.nc", args.runs / f"{case}_parts")
            rep["parts"] = {k: {"s": s, "bytes": b} for k, (s, b) in parts.items()}
            print(f"## {case}: parts (in process, from {run_dir / 'results.nc'})\n")
            print(_fmt_table(["part", "s", "size"], [[k, f"{s:.2f}", _mb(b)] for k, (s, b) in parts.items()]) + "\n",
                  flush=True)
        if "transfers" not in args.skip and case == "fig7":
            counts = count_transfers(config, overrides, args.runs / f"{case}_transfers")
            rep["transfers"] = counts
            print(f"## {case}: device-to-host fetches per section (in process)\n")
            print(_fmt_table(["section", "np.asarray of a jax.Array", "jax.device_get", "arrays fetched"],
                             [[k, v["asarray"], v["device_get"], v["arrays"]] for k, v in counts.items()]) + "\n",
                  flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
