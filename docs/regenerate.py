"""Every number and figure that README.md and docs/ quote, regenerated from runs of the shipped configs.

The steps:

``python docs/regenerate.py run [NAME ...] [--jobs N] [--runs DIR]``
    runs the shipped configs through the CLI, each into ``DIR/NAME`` (default ``docs/runs``): the results files,
    JSON reports and figures that the docs describe. ``NAME`` picks runs (default: every run of :data:`RUNS`
    marked ``cpu``; ``gpu`` names the GPU-sized ones, ``all`` both). Runs go in parallel, ``--jobs`` at a time.
    The run ``derived`` is ``python docs/regenerate.py derive DIR/derived``: numbers that follow from the shipped
    configs by a formula, a linearization or a closed form (no simulation), in ``derived.json``.
``python docs/regenerate.py collect [--runs DIR]``
    reads those runs (no JAX), writes ``docs/numbers.json`` (every quoted number as the text the docs show, the
    wall time of a run as ``NAME.wall_s`` from its ``run.json``, and the worked binomial examples ``binomial.*``)
    and copies the figures the docs show (:data:`FIGURES`) into ``docs/img``.
``python docs/regenerate.py fill``
    rewrites every marked number of the docs from ``docs/numbers.json``.
``python docs/regenerate.py check``
    compares every quoted number in README.md and docs/*.md with ``docs/numbers.json`` (what
    ``tests/test_docs_numbers.py`` does in CI).

A quoted number is marked in the Markdown source as ``<!--n:KEY-->TEXT<!--/n-->`` (the comments do not render):
``check`` fails when TEXT differs from ``numbers.json[KEY]``, when KEY is unknown, or when a key of
``numbers.json`` is quoted nowhere. A number the docs state as a bound that a test asserts names that test instead
of a marker. The small runs are committed under ``docs/runs``; the optimizer runs (``optimize_2d``, ``optimize_4d``)
are not, and the docs quote none of their numbers; the paper-resolution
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
    "quadrotor_failures": _sweep("quadrotor_failures"),
    "multicopter_com_offset": _sweep("multicopter_com_offset"),
    "derived": Run(("docs/regenerate.py", "derive", "{out}")),
    "fig6_paper": _sweep("fig6_saturation", where="gpu"),
    "fig7_paper": _sweep("fig7_montecarlo", where="gpu"),
}


#: Rough relative lengths of the runs (the longest start first).
LENGTH = {"optimize_4d": 10, "optimize_2d": 6, "sensitivity_inertia": 6, "reevaluate_4d_principal": 5,
          "reevaluate_4d_entries": 5, "reevaluate_2d_principal": 5, "hexarotor_tilt": 5, "sensitivity_rate": 5,
          "sensitivity_actuator": 5, "sensitivity_axes": 4, "hexarotor_simulate": 3, "paper_sweep": 3,
          "quadrotor_failures": 3, "multicopter_com_offset": 2}


def run_one(name: str, runs: Path, env: dict | None = None, timeout: float | None = None) -> tuple[str, int, float]:
    """Run ``RUNS[name]`` into ``runs/name`` (a fresh folder), stopped after ``timeout`` seconds (exit code -9);
    returns (name, exit code, wall seconds)."""
    run = RUNS[name]
    out = runs / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    where = os.path.relpath(out, ROOT) if out.resolve().is_relative_to(ROOT) else str(out)  # as a user types it
    argv = [a.replace("{out}", where) for a in run.argv]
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
        print(f"docs/regenerate.py: unknown run {unknown[0]!r} (known: {', '.join(RUNS)})", file=sys.stderr)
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


# --------------------------------------------------------------------------------------------------- derive
def _quadrotor_derived() -> dict:
    """The Fritsch quadrotor's numbers that follow from ``configs/quadrotor_simulate.yaml`` and
    ``configs/quadrotor_sweep.yaml`` by a formula: the spring torque c_phi sin(phi_l) of the acceleration phase
    (N m), the linear decay rate delta/(2 J1) of the sweep's lightest damping (1/s), and the time at which a start
    1e-6 rad from the undesired equilibrium leaves it by 0.1 rad by the linearization J1 x'' + delta x' - c' x = 0,
    c' = c_phi sin(phi_l)/sin(phi_u), from (1e-6, 0) (its growing mode's amplitude included) (s)."""
    import mcdesign
    sim = mcdesign.load_config(ROOT / "configs" / "quadrotor_simulate.yaml")
    sweep = mcdesign.load_config(ROOT / "configs" / "quadrotor_sweep.yaml")
    J1 = float(sim.parameters.inertia[0])
    c, d = sim.parameters.c_phi, sim.parameters.delta_phi
    pl, pu = math.radians(sim.parameters.phi_l_deg), math.radians(sim.parameters.phi_u_deg)
    c_u = c * math.sin(pl) / math.sin(pu)
    lp, lm = ((-d + s * math.sqrt(d * d + 4 * J1 * c_u)) / (2 * J1) for s in (1, -1))
    lightest = min(sweep.sweep.y.values)
    return {"spring_torque_Nm": c * math.sin(pl), "lightest_delta": lightest,
            "lightest_decay_rate": lightest / (2 * J1),
            "leave_time_linear_s": math.log(0.1 / (1e-6 * -lm / (lp - lm))) / lp}


def _hexarotor_derived() -> dict:
    """The Michieletto hexarotor's numbers that follow from ``configs/hexarotor_simulate.yaml`` by a short
    computation: the hover rates (Hz) of the opposite tilted hover ``d* = (0, -sin, cos)``; the eigenvalues
    (1/s) of the ideal continuous closed loop linearized (``jax.jacfwd``) at the tilted hover, with the exact
    ``omega_dd`` and with Box 1 (30)-(35); the position gain ``k_eff = k_pp m k_Delta / (k_pd + m k_Delta)`` (N/m)
    and the steady altitude error ``-(k_pd/m + k_Delta) dm g / (k_Delta k_pp)`` (m) of a 5 % mass error."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.flatten_util import ravel_pytree

    import mcdesign
    from mcdesign.hexarotor.controller import ZeroMomentController, ideal_closed_loop_rhs
    from mcdesign.hexarotor.scenarios import vehicle_controller_params, vehicle_plant_params
    from mcdesign.hexarotor.schema import tilted_direction, vehicle_analysis
    from mcdesign.rotations import quat_from_rpy

    cfg = mcdesign.load_config(ROOT / "configs" / "hexarotor_simulate.yaml")
    tp = cfg.simulation.three_phase
    roll = math.radians(tp.tilt_roll_deg)
    opposite = vehicle_analysis(cfg.vehicle, d_star=tilted_direction(-tp.tilt_roll_deg))[4]
    pos, axes, _, _, an = vehicle_analysis(cfg.vehicle, d_star=tilted_direction(tp.tilt_roll_deg))
    pp = vehicle_plant_params(cfg, pos, axes, False)
    cp = vehicle_controller_params(cfg, an, 1.0)
    ref = {"p": jnp.asarray(tp.reference_positions[1], float), "d": jnp.asarray(an.d_star),
           "q_r": quat_from_rpy(*np.radians(tp.reference_orientation_rpy_deg)), "k_q": jnp.asarray(0.0)}
    m, g = cfg.vehicle.mass, cfg.vehicle.gravity
    q = quat_from_rpy(roll, 0.0, 0.0)
    hover = ({"p": ref["p"], "q": q, "v": jnp.zeros(3), "w": jnp.zeros(3), "rotor": jnp.zeros(len(pos))}, q,
             jnp.asarray(m * g))
    flat, unravel = ravel_pytree(hover)
    eig = {}
    for omega_dd in ("exact", "box1"):
        rhs = ideal_closed_loop_rhs(ZeroMomentController(omega_dd=omega_dd), cp, pp, ref)
        A = np.asarray(jax.jit(jax.jacfwd(lambda z: ravel_pytree(rhs(unravel(z)))[0]))(flat))
        ev = np.linalg.eigvals(A)
        eig[omega_dd] = sorted((float(e.real) for e in ev if e.real > 1e-3), reverse=True)
        eig[f"{omega_dd}_max_real"] = float(ev.real.max())
    gn = cfg.controller.gains
    dm = 0.05 * m
    return {"hover_rates_opposite_hz": [float(r) for r in opposite.hover_rates_hz],
            "unstable_eig_exact": eig["exact"], "unstable_eig_box1": eig["box1"],
            "max_real_eig_exact": eig["exact_max_real"],
            "k_eff": gn.k_pp * m * gn.k_Delta / (gn.k_pd + m * gn.k_Delta),
            "mass_offset_5pct_m": -(gn.k_pd / m + gn.k_Delta) * dm * g / (gn.k_Delta * gn.k_pp)}


def _optimize_derived(runs: Path) -> dict:
    """The closed-form terms of the Monospinner designs that the committed re-evaluations fly
    (``runs/reevaluate_{2d,4d}_principal/comparison.json``, ``designs``: the rounded optima of an optimizer run and
    the paper's design), from ``mcdesign.monospinner.optimize.Problem.terms`` of ``configs/optimize_{2d,4d}.yaml``:
    log10 P(sat) (46)-(54), hover thrust / max thrust, mass (kg), the hover Jacobian's smallest singular value."""
    import jax
    import jax.numpy as jnp

    import mcdesign
    from mcdesign.monospinner.optimize import Problem, make_problem

    out = {}
    for which in ("2d", "4d"):
        designs = _json(runs / f"reevaluate_{which}_principal", "comparison.json")["designs"]
        setup, ocfg, _ = make_problem(mcdesign.load_config(ROOT / "configs" / f"optimize_{which}.yaml"))
        terms = jax.jit(jax.vmap(Problem(setup, ocfg, use_montecarlo=False).terms))
        t = terms(jnp.asarray([designs["best"], designs["reference"]], float))
        out[which] = {name: {"design": designs[name], **{k: float(t[k][i]) for k in (
            "log10_p_sat", "thrust_fraction", "mass", "hover_sigma_min", "valid")}}
            for i, name in enumerate(("best", "reference"))}
    return out


def derive(out: Path) -> dict:
    """The run ``derived``: numbers that follow from the shipped configs (and, for the Monospinner designs, the
    committed re-evaluation runs beside ``out``) by a formula, a linearization or a closed form (no simulation),
    written to ``out/derived.json``."""
    numbers = {"quadrotor": _quadrotor_derived(), "hexarotor": _hexarotor_derived(),
               "optimize": _optimize_derived(out.parent)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "derived.json").write_text(json.dumps(numbers, indent=1) + "\n")
    return numbers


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


def _counts(da):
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
        "eigenvalues": _eigenvalues(r["eigenvalues"], 3),
        "controllable": "yes" if r["controllable"] else "no",
        "thrust_headroom": f"{h['f_bar'] / h['thrust_fraction_of_max'] - h['f_bar']:.1f}",
        "full_system_stabilizable": "yes" if r["full_system_stabilizable"] else "no",
        "A_c_max_difference": f"{_published_difference(r['A_c']):.4f}",
    }


def _published_difference(A_c) -> float:
    """The largest entrywise difference of ``A_c`` from (56) as ``mcdesign/data/monospinner.yaml`` prints it."""
    import numpy as np
    import yaml
    data = yaml.safe_load((ROOT / "mcdesign" / "data" / "monospinner.yaml").read_text())
    return float(np.abs(np.asarray(A_c, float) - np.asarray(data["published"]["A_c_eq56"], float)).max())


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


def _eigenvalues(pairs, digits: int = 2) -> str:
    """Eigenvalues given as ``[re, im]`` pairs as the docs write them: conjugate pairs as ``a ± bi``, repeated
    ones with ``(×n)``, ascending real parts, positive ones with a ``+`` ("-21.33 ± 3.40i (×2), -2.31, +9.03")."""
    counts: dict[tuple[float, float], int] = {}
    for re_, im in pairs:
        if im < 0:
            continue  # counted with its conjugate
        key = (round(re_, digits) + 0.0, round(im, digits) + 0.0)
        counts[key] = counts.get(key, 0) + 1
    parts = []
    for (re_, im), n in sorted(counts.items()):
        text = f"{re_:+.{digits}f}" if re_ > 0 else f"{re_:.{digits}f}"
        if im > 0:
            text += f" ± {im:.{digits}f}i"
        parts.append(text + (f" (×{n})" if n > 1 else ""))
    return ", ".join(parts)


def _seq(values, fmt: str = "{:.2f}") -> str:
    """A vector as "(a, b, c)"."""
    return "(" + ", ".join(fmt.format(float(v)) for v in values) + ")"


def _range(values, fmt: str = "{:.0f}") -> str:
    """The smallest and the largest of ``values`` as "a-b" (one number when they print alike)."""
    lo, hi = fmt.format(float(min(values))), fmt.format(float(max(values)))
    return lo if lo == hi else f"{lo}-{hi}"


@extractor("quadrotor_simulate")
def _quadrotor_simulate(folder: Path) -> dict[str, str]:
    s = _json(folder, "quadrotor_summary.json")
    lin, mc, und = s["linearization"], s["montecarlo"], s["undesired_equilibrium"]
    ident = s["error_identity"]["max_abs_difference"]
    pct = mc["settle_time_percentiles"]
    out = {"eig_desired": _eigenvalues(lin["eig_desired"]), "eig_undesired": _eigenvalues(lin["eig_undesired"]),
           "unstable_undesired": f"{lin['n_unstable_undesired']}",
           "stable_undesired": f"{sum(e[0] < 0 for e in lin['eig_undesired'])}",
           "identity.cone": _g(ident["cone"]), "identity.lissajous": _g(ident["lissajous"]),
           "mc.vehicles": f"{mc['vehicles']}", "mc.failures": f"{mc['failures']}",
           "mc.settle": " / ".join(f"{pct[q]:.2f}" for q in ("50", "90", "99", "100")),
           "mc.max_V_increase": _g(mc["max_V_increase"], 1),
           "mc.excess_xy": _g(mc["max_excess_tau_tilde_xy"]), "mc.excess_z": _g(mc["max_excess_tau_tilde_z"]),
           "setpoint.max_V_increase": _g(s["setpoint"]["max_V_increase"]), "setpoint.V0": f"{s['setpoint']['V0']:.1f}",
           "setpoint.settle": f"{s['setpoint']['settle_time']:.3f}",
           "setpoint.time_optimal": f"{s['setpoint']['time_optimal_bound']:.3f}",
           "undesired.exact_final_phi": f"{und['exact']['final_phi_deg']:g}",
           "undesired.leave": f"{und['offset_1e-6']['time_to_leave_0.1rad']:.3f}"}
    for name in ("cone", "lissajous"):
        out[f"{name}.settle"] = f"{s[name]['settle_time']:.2f}"
        out[f"{name}.final_phi_deg"] = _g(s[name]["final_phi_deg"], 1)
    out["max_tau_z"] = f"{max(s[n]['max_tau_z'] for n in ('setpoint', 'cone', 'lissajous')):.3f}"
    return out


@extractor("quadrotor_sweep")
def _quadrotor_sweep(folder: Path) -> dict[str, str]:
    import numpy as np
    ds = _results(folder)
    x, y = _dim(ds, "c_phi"), _dim(ds, "delta_phi")
    ff = ds["failure_fraction"].transpose(x, y)
    pct = ds["settle_time_percentile"].transpose(x, y, "percentile")
    p50, p90 = pct.sel(percentile=50.0).values, pct.sel(percentile=90.0).values
    deltas = [float(v) for v in ds[y].values]
    clean = [d for d in deltas if all(float(ff.sel({y: e}).max()) == 0 for e in deltas if e >= d)]
    i, j = np.unravel_index(np.lexsort((p50.ravel(), p90.ravel()))[0], p90.shape)
    lightest, heaviest = min(deltas), max(deltas)
    excess = max(float(ds["excess_tau_tilde_xy"].max()), float(ds["excess_tau_tilde_z"].max()))
    return {"vehicles": f"{ds.sizes['vehicle']}", "all_converge_from": _key(min(clean)),
            "fastest.c_phi": _key(ds[x].values[i]), "fastest.delta_phi": _key(ds[y].values[j]),
            "fastest.p50": f"{p50[i, j]:.2f}", "fastest.p90": f"{p90[i, j]:.2f}",
            "lightest.delta_phi": _key(lightest), "heaviest.delta_phi": _key(heaviest),
            "lightest.failure_percent": _range(100 * ff.sel({y: lightest}).values),
            "heaviest.p90": _range(pct.sel({y: heaviest, "percentile": 90.0}).values, "{:.2g}"),
            "max_excess": _g(excess)}


@extractor("hexarotor_simulate")
def _hexarotor_simulate(folder: Path) -> dict[str, str]:
    s = _json(folder, "summary.json")
    a = s["analysis"]
    r2 = a["hover_rates_phase2_hz"]
    slow = [r2[0], r2[3]]
    out = {"rank_F": f"{a['rank_F']}", "rank_M": f"{a['rank_M']}",
           "sv_MFbar": ", ".join(_g(v, 3) for v in a["singular_values_M_Fbar"]),
           "u_bar_phase1": _range(a["u_bar_phase1"]), "hover_phase1": _range(a["hover_rates_phase1_hz"], "{:.2f}"),
           "d_star_phase2": _seq(a["d_star_phase2"], "{:.4f}").replace("0.0000", "0"),
           "u_bar_phase2": _seq(a["u_bar_phase2"], "{:.0f}"), "hover_phase2": _seq(r2),
           "hover_phase2.rotors14": _range(slow, "{:.1f}"), "zero_moment_dim": f"{a['zero_moment_directions_dim']}",
           "hover_phase2.others": _range([r2[i] for i in (1, 2, 4, 5)], "{:.1f}")}
    for tag in ("ideal", "realistic"):
        t = s[f"three_phase_{tag}"]
        out.update({f"{tag}.min_height": f"{t['phase1_min_height_m']:.3f}",
                    f"{tag}.takeoff": f"{t['phase1_takeoff_s']:.2f}",
                    f"{tag}.p1_settle": f"{t['phase1_position_settle_s']:.2f}",
                    f"{tag}.f_end": f"{t['phase1_f_end']:.4f}",
                    f"{tag}.f_rel_err_percent": _pct(t["phase1_f_rel_err_end"], 2),
                    f"{tag}.roll_settle": f"{t['phase2_roll_settle_s']:.2f}",
                    f"{tag}.p2_settle": f"{t['phase2_position_settle_s']:.2f}",
                    f"{tag}.p3_settle": f"{t['phase3_orientation_settle_s']:.2f}",
                    f"{tag}.p3_err_end": f"{t['phase3_orientation_err_end_deg']:.2f}",
                    f"{tag}.p3_position_err_mm": f"{1000 * t['phase3_position_err_max_m']:.1f}",
                    f"{tag}.rates_change": _g(t["rates_change_phase2_to_3_hz"], 1),
                    f"{tag}.thrust_reaches_mg": f"{t['phase1_thrust_reaches_mg_s']:.2f}"})
        f5 = s[f"fig5_{tag}"]
        out[f"{tag}.fig5_worst_settle"] = f"{f5['max_settle_s']:.2f}"
        out[f"{tag}.fig5_max_sat_percent"] = _pct(max(c["sat_fraction"] for c in f5["cases"]))
        out[f"{tag}.fig5_min_rate"] = f"{min(c['min_rate_cmd_hz'] for c in f5['cases']):.0f}"
    t = s["three_phase_ideal"]
    out["mg"] = f"{t['mg']:.3f}"
    out["ideal.sink_cm"] = f"{-100 * t['phase1_min_height_m']:.0f}"
    cases = s["fig5_ideal"]["cases"] + s["fig5_realistic"]["cases"]
    out["fig5_max_position_err"] = f"{max(c['max_position_err_m'] for c in cases):.1f}"
    out["fig5_max_rate_cmd"] = f"{max(c['max_rate_cmd_hz'] for c in cases):.0f}"
    return out


@extractor("hexarotor_tilt")
def _hexarotor_tilt(folder: Path) -> dict[str, str]:
    import numpy as np
    ds = _results(folder)
    a, b = _dim(ds, "alpha"), _dim(ds, "beta")
    n = ds.sizes["vehicle"]

    def at(name, lo=None, hi=None):
        """The finite values of ``name`` over the cells with lo <= |alpha| <= hi."""
        alpha = np.abs(ds[a].values)
        keep = np.ones(alpha.shape, bool) if lo is None else (alpha >= lo) & (alpha <= (np.inf if hi is None else hi))
        v = ds[name].transpose(a, b).values[keep].ravel()
        return v[np.isfinite(v)]

    lost = at("failures", 0, 15)
    nominal = ds["nominal_min_hover_rate_hz"].transpose(a, b)
    above = [float(v) for v in ds[a].values if np.all(nominal.sel({a: v}).values >= 60)]
    first = min(above)
    design = {a: ds.attrs["design_alpha_deg"], b: ds.attrs["design_beta_deg"]}
    cell = lambda name: float(ds[name].sel(design, method="nearest").item())  # noqa: E731
    feasible = ds["median_position_error_m"].where(ds["hover_feasible"]).values
    return {"vehicles": f"{n}", "lost": _range(lost), "lost_saturated_percent": _range(100 * at("saturation_fraction", 0, 15)),
            "a20.nominal_min": _range(at("nominal_min_hover_rate_hz", 20, 20)),
            "a20.saturated_percent": _range(100 * at("saturation_fraction", 20, 20)),
            "a20.failures": f"{int(at('failures', 20, 20).sum())}", "a20.vehicles": f"{at('failures', 20, 20).size * n}",
            "a25up.failures": f"{int(at('failures', 25).sum())}",
            "a25up.max_saturated_percent": _pct(at("saturation_fraction", 25).max()),
            "a25.worst": _range(at("worst_steady_rate_hz", 25, 30)),
            "a45.worst": _range(at("worst_steady_rate_hz", 45, 45)),
            "a25.lowest": _range(at("lowest_steady_rate_hz", 25, 25)),
            "a45.lowest": _range(at("lowest_steady_rate_hz", 45, 45)),
            "design.rates": f"{cell('lowest_steady_rate_hz'):.0f}-{cell('worst_steady_rate_hz'):.0f}",
            "nominal60_from": _key(first),
            "nominal60_at_beta0": f"{float(nominal.sel({a: first, b: 0.0}).item()):.1f}",
            "feasible_median_error": _range(feasible[np.isfinite(feasible)], "{:.2f}")}


def _set_key(failed: str) -> str:
    """A failed set of ``vehicle.failed_rotors`` as a part of a key: "none", "0", "0,2" -> "0_2"."""
    return str(failed).replace(",", "_")


def _multicopter_cell(cell, n: int) -> dict[str, str]:
    """The numbers of one cell of a multicopter study: whether it hovers, the spin rate (rad/s), the any-rotor
    saturation probability per step (log10), the largest hover thrust (N), the Monte Carlo failures of ``n``
    with their 95 % interval, the median final distance (m) and the percentage of the vehicles' control steps
    with a working rotor at 0 or f_max."""
    import numpy as np
    out = {"hover": "yes" if bool(cell["hover_ok"].item()) else "no",
           "omega": f"{float(cell['omega_bar'].item()):.1f}",
           "log10_p_sat": f"{float(cell['log10_p_sat'].item()):.1f}",
           "largest_thrust": f"{float(cell['f_bar'].max()):.2f}"}
    f = float(cell["failures"].item())
    if np.isfinite(f) and f >= 0:
        out.update(failures=f"{int(f)}", interval=_ci(int(f), n),
                   median_distance=f"{float(cell['median_final_distance'].item()):.2f}",
                   saturated_percent=_pct(float(cell["saturated_fraction"].item())))
    return out


def _listed(items: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


@extractor("quadrotor_failures")
def _quadrotor_failures(folder: Path) -> dict[str, str]:
    """Per failed set (``SET``: ``none``, ``0``, ``0_2``, ...) and CoM offset along x (``xOFFSET``): the cell's
    numbers (:func:`_multicopter_cell`); the cells with a hover; the failed set with the most failures at the
    nominal geometry (offset 0) against the one with the next most (Fisher's two-sided test) and against itself
    at the largest offset, and the other failed sets' failures at the nominal geometry together."""
    import numpy as np
    import yaml
    ds = _results(folder)
    n = _vehicles(ds)
    fs, dx = _dim(ds, "vehicle.failed_rotors"), _dim(ds, "vehicle.com_offset_B.0")
    out = {"vehicles": f"{n}", "duration_s": _key(yaml.safe_load(ds.attrs["config_yaml"])["montecarlo"]["duration_s"]),
           "cells": f"{ds[fs].size * ds[dx].size}", "hover_cells": f"{int(ds['hover_ok'].sum())}",
           "mc_cells": f"{int(np.isfinite(_counts(ds['failures'])).sum())}",
           "offsets": _listed([f"{100 * float(v):g}" for v in ds[dx].values]),
           "largest_offset": f"{100 * float(ds[dx].values.max()):g}"}
    for failed in ds[fs].values:
        for offset in ds[dx].values:
            cell = ds.sel({fs: failed, dx: offset})
            for key, text in _multicopter_cell(cell, n).items():
                out[f"{_set_key(failed)}.x{_key(offset)}.{key}"] = text
    nominal = _counts(ds["failures"].sel({dx: 0.0}))
    order = np.argsort(-np.where(np.isfinite(nominal), nominal, -1), kind="stable")
    worst, second = (str(ds[fs].values[i]) for i in order[:2])
    k_worst, k_second = int(nominal[order[0]]), int(nominal[order[1]])
    largest = float(ds[dx].values.max())
    k_offset = int(_counts(ds["failures"].sel({fs: worst, dx: largest})))
    k_others, n_others = int(np.nansum(nominal) - k_worst), int((np.isfinite(nominal).sum() - 1) * n)
    out.update({"worst": worst, "second": second, "second_failures": f"{k_second}",
                "fisher_worst_second": _fisher(k_worst, k_second, n),
                "fisher_worst_offset": _fisher(k_offset, k_worst, n),
                "others_nominal_failures": f"{k_others}", "others_nominal_vehicles": f"{n_others}"})
    return out


@extractor("multicopter_com_offset")
def _multicopter_com_offset(folder: Path) -> dict[str, str]:
    """Per CoM offset (``xDX.yDY``, m): the cell's numbers (:func:`_multicopter_cell`); the failures over every
    cell, and the cells with a hover."""
    import numpy as np
    ds = _results(folder)
    n = _vehicles(ds)
    dx, dy = _dim(ds, "vehicle.com_offset_B.0"), _dim(ds, "vehicle.com_offset_B.1")
    f = _counts(ds["failures"])
    out = {"vehicles": f"{n}", "cells": f"{ds[dx].size * ds[dy].size}", "hover_cells": f"{int(ds['hover_ok'].sum())}",
           "failures_total": f"{int(np.nansum(f))}", "vehicles_total": f"{int(np.isfinite(f).sum()) * n}",
           "offsets": ", ".join(f"{100 * float(v):g}" for v in ds[dx].values),
           "omega": _range(np.abs(ds["omega_bar"].values.ravel()), "{:.1f}")}
    for x in ds[dx].values:
        for y in ds[dy].values:
            for key, text in _multicopter_cell(ds.sel({dx: x, dy: y}), n).items():
                out[f"x{_key(x)}.y{_key(y)}.{key}"] = text
    return out


@extractor("derived")
def _derived(folder: Path) -> dict[str, str]:
    d = _json(folder, "derived.json")
    q, h = d["quadrotor"], d["hexarotor"]
    opp = h["hover_rates_opposite_hz"]
    out = {"quadrotor.spring_torque": f"{q['spring_torque_Nm']:.3f}",
            "quadrotor.lightest_decay_rate": f"{q['lightest_decay_rate']:.1f}",
            "quadrotor.leave_time_linear": f"{q['leave_time_linear_s']:.3f}",
            "hexarotor.opposite.rotors14": _range([opp[0], opp[3]], "{:.1f}"),
            "hexarotor.opposite.others": _range([opp[i] for i in (1, 2, 4, 5)], "{:.1f}"),
            "hexarotor.box1_unstable": " and ".join(f"{e:+.3f}" for e in h["unstable_eig_box1"]),
            "hexarotor.box1_unstable_count": f"{len(h['unstable_eig_box1'])}",
            "hexarotor.k_eff": f"{h['k_eff']:.2f}", "hexarotor.mass_offset": f"{h['mass_offset_5pct_m']:.2f}"}
    for which, designs in d["optimize"].items():
        for name, t in designs.items():
            key = f"optimize.{which}.{name}"
            out.update({f"{key}.log10_p": f"{t['log10_p_sat']:.3f}", f"{key}.thrust_percent": _pct(t["thrust_fraction"]),
                        f"{key}.mass": f"{t['mass']:.4f}", f"{key}.sigma_min": _g(t["hover_sigma_min"]),
                        f"{key}.design": _seq(t["design"], "{:g}")})
            for i, v in enumerate(t["design"]):
                out[f"{key}.design.{i}"] = f"{v:g}"
    return out


def _binomial_examples() -> dict[str, str]:
    """The worked examples of docs/optimize.md ("Judging a design claim") and docs/sensitivity.md, from
    ``mcdesign.binomial``: the 95 % Clopper-Pearson interval of a 15 % failure fraction at 200 and at 2000 vehicles
    and of 1 failure of 12, and Fisher's two-sided test of 300 against 240 failures of 2000 (computed by
    ``collect``, no run)."""
    from mcdesign.binomial import clopper_pearson
    lo, hi = clopper_pearson(300, 2000)
    lo12, hi12 = clopper_pearson(1, 12)
    return {"ci_15pct_200": _ci(30, 200), "halfwidth_15pct_2000": _pct((float(hi) - float(lo)) / 2),
            "ci_1_of_12": f"{100 * float(lo12):.1f}-{100 * float(hi12):.0f} %",
            "fisher_300_240_of_2000": _fisher(300, 240, 2000)}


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
    "multicopter_failures.png": "quadrotor_failures/grid_failures.png",
    "multicopter_com_offset.png": "multicopter_com_offset/grid_failures.png",
    **{f"quadrotor_{n}.png": f"quadrotor_simulate/quadrotor_{n}.png"
       for n in ("setpoint", "tracking", "error_identity", "montecarlo")},
    **{f"hexarotor_{n}_{tag}.png": f"hexarotor_simulate/hexarotor_{n}_{tag}.png"
       for n in ("three_phase", "fig5") for tag in ("ideal", "realistic")},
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
        if (folder / "run.json").is_file():
            numbers[f"{name}.wall_s"] = f"{_json(folder, 'run.json')['wall_s']:.0f}"
    numbers.update({f"binomial.{key}": text for key, text in _binomial_examples().items()})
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
    d = sub.add_parser("derive", help="the run 'derived': numbers computed from the shipped configs")
    d.add_argument("out", type=Path)
    sub.add_parser("check")
    sub.add_parser("fill", help="rewrite every marked number of the docs from docs/numbers.json")
    args = p.parse_args(argv)
    if args.command == "run":
        return cmd_run(args.names, args.runs, args.jobs, args.timeout)
    if args.command == "derive":
        derive(args.out)
        return 0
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
