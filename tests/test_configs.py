"""Every shipped config runs as a user runs it, and every shipped YAML reads the same under any YAML 1.1 reader.

``test_shipped_config_runs`` takes every file of ``configs/`` (globbed: a new config is collected automatically and
fails until :func:`commands_of` knows which command it is for) and runs that command through the CLI in-process
(``mcdesign.cli.main``, output captured, so the compiled programs are shared between configs) at a tiny size set
with ``--set``: exit code 0, and results, figures and summaries written and non-empty. The tiny sizes are one per
model and command, so that configs of the same model share shapes and therefore compiled programs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from mcdesign.config import load_yaml, validate_config
from mcdesign.registry import model_of
from mcdesign.results import read_dataset
from tests.conftest import run_cli

pytestmark = pytest.mark.slow  # end to end: run by .ci/run after the README's command

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "configs").glob("*.yaml"))
PACKAGE_DATA = sorted((REPO / "mcdesign" / "data").glob("*.yaml"))
TEST_CONFIGS = sorted((REPO / "tests" / "configs").glob("*.yaml"))
BAD_CONFIGS = sorted((REPO / "tests" / "bad_configs").glob("*.yaml"))

#: Tiny sizes of each (model, command). Monospinner design grids: the 2 x 2 cells around the chosen design (the
#: sensitivity configs' single cell grows to the same 2 x 2, so all share one design and one Monte Carlo program
#: per perturbation model and control rate).
TINY = {
    ("monospinner", "design"): ["design.x=[-0.36, -0.32]", "design.y=[-0.07, -0.03]", "design.resolution=0.04",
                                "sweep.chunk_size=4"],
    ("monospinner", "montecarlo"): ["montecarlo.vehicles=2", "montecarlo.duration_s=0.05", "montecarlo.chunk_cells=4"],
    ("monospinner", "optimize"): ["optimize.iterations=2", "optimize.starts=2",
                                  "optimize.evaluate.vehicles=2", "optimize.evaluate.duration_s=0.05",
                                  "optimize.heatmap.resolution=0.08", "optimize.heatmap.montecarlo_resolution=0.12",
                                  "optimize.montecarlo.vehicles=2", "optimize.montecarlo.duration_s=0.05"],
    ("quadrotor_fritsch", "sweep"): ["sweep.x.values=[2.4, 3.8]", "sweep.y.values=[0.04, 0.32]", "sweep.vehicles=4",
                                     "sweep.chunk_cells=2", "sweep.horizon=1.0", "sweep.percentiles=[50, 90]"],
    # the sizes of tests/quadrotor/test_study.py's simulate config (its compiled programs)
    ("quadrotor_fritsch", "simulate"): ["simulation.horizon=3.0", "montecarlo.vehicles=8", "montecarlo.horizon=1.0"],
    # the sizes of configs/hexarotor_tilt_small.yaml, which tests/hexarotor/test_study.py sweeps (its programs)
    ("hexarotor_michieletto", "sweep"): ["sweep.alpha_deg=[0, 30]", "sweep.beta_deg=[0, 10]", "sweep.vehicles=3",
                                         "sweep.chunk_cells=2", "sweep.duration_s=6", "sweep.steady_window_s=[5, 6]"],
    # the shipped sizes, which tests/hexarotor/test_study.py simulates (its compiled rollouts)
    ("hexarotor_michieletto", "simulate"): [],
    # every multicopter config: a Monte Carlo of 2 vehicles over 0.05 s per cell (the grids are small as shipped;
    # a failure in flight moves to 0.02 s, see overrides)
    ("multicopter", "sweep"): ["montecarlo.vehicles=2", "montecarlo.duration_s=0.05"],
}


def commands_of(path: Path) -> list[str]:
    """The commands a shipped config is for: ``optimize`` for ``optimize_*``, ``simulate`` for ``*_simulate``,
    ``analyze`` then ``sweep`` for ``monospinner_paper``, ``sweep`` for the grid studies (a ``design:`` or
    ``grid:`` block, or a model's own ``sweep:`` grid). Anything else fails, naming the file."""
    name, cfg = path.stem, load_yaml(path)
    if name.startswith("optimize_"):
        assert "optimize" in cfg, f"{path.name}: an optimize_* config needs an optimize block"
        return ["optimize"]
    if name.endswith("_simulate"):
        return ["simulate"]
    if name == "monospinner_paper":
        return ["analyze", "sweep"]
    if "design" in cfg or "grid" in cfg or (cfg.get("model") != "monospinner" and "sweep" in cfg):
        return ["sweep"]
    raise AssertionError(f"configs/{path.name}: tests/test_configs.py does not know which command this config is "
                         "for; add it to commands_of")


def overrides(cfg: dict, command: str) -> list[str]:
    model = cfg.get("model", "monospinner")
    if model != "monospinner":
        sets = list(TINY[(model, command)])
        if (cfg.get("montecarlo") or {}).get("failure", {}).get("at_s") is not None:
            sets.append("montecarlo.failure.at_s=0.02")  # a failure in flight within the tiny flight
        return sets
    if command == "optimize":
        return TINY[(model, "optimize")] + TINY[(model, "design")]
    sets = list(TINY[(model, "montecarlo")])
    if "design" in cfg:
        sets += TINY[(model, "design")]
    return sets


def _written(folder: Path, pattern: str) -> list[Path]:
    files = sorted(folder.glob(pattern))
    for f in files:
        assert f.stat().st_size > 0, f"{f.name} is empty"
    return files


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_config_runs(path, tmp_path):
    cfg = load_yaml(path)
    for command in commands_of(path):
        sets = [a for s in overrides(cfg, command) for a in ("--set", s)]
        if command == "analyze":
            rc, so, se = run_cli(["analyze", path, "--json", *sets])
            assert rc == 0, se
            report = json.loads(so.strip().splitlines()[-1])
            assert report["hover_ok"] and np.isfinite(report["saturation"]["log10_p_sat"])
            continue
        out = tmp_path / command
        rc, so, se = run_cli([command, path, "--out", out, *sets])
        assert rc == 0, f"mcdesign {command} configs/{path.name} exited {rc}: {se.strip().splitlines()[-1:]}"
        if command == "sweep":
            ds = read_dataset(out / "results.nc")
            assert ds.data_vars and all(ds[v].size > 0 for v in ds.data_vars)
            varying = [d for d in ds.dims if ds.sizes[d] > 1 and d not in ("axis", "percentile")]
            if varying:  # one explicit vehicle without a grid has no map
                assert _written(out, "*.png") and _written(out, "*.svg"), f"no figures from {path.name}"
            if "failure_fraction" in ds:  # a Monte Carlo ran somewhere
                assert np.isfinite(ds["failure_fraction"].values).any()
        else:
            figures = _written(out, "**/*.png")
            summaries = _written(out, "**/*.json")
            assert figures, f"no figures from {command} {path.name}"
            assert summaries, f"no summary from {command} {path.name}"
            json.loads(summaries[0].read_text())
            assert json.loads(so.strip().splitlines()[-1] if command == "optimize" else so)


# ------------------------------------------------------------------------------------------------------------
# YAML 1.1: `6e-06` is a string there (a float needs a dot and a signed exponent); every shipped YAML must read the
# same under plain PyYAML as under the package's loader, and every shipped config must validate read that way.
# ------------------------------------------------------------------------------------------------------------

def _differences(a, b, path=""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in set(a) | set(b):
            yield from _differences(a.get(k), b.get(k), f"{path}.{k}" if path else str(k))
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _differences(x, y, f"{path}.{i}")
    elif type(a) is not type(b) or a != b:
        yield f"{path}: {a!r} (YAML 1.1) vs {b!r}"


@pytest.mark.parametrize("path", CONFIGS + PACKAGE_DATA + TEST_CONFIGS + BAD_CONFIGS,
                         ids=[str(p.relative_to(REPO)) for p in CONFIGS + PACKAGE_DATA + TEST_CONFIGS + BAD_CONFIGS])
def test_shipped_yaml_reads_the_same_under_yaml_1_1(path):
    plain = yaml.safe_load(path.read_text())
    assert list(_differences(plain, load_yaml(path))) == []
    if path in CONFIGS or path in TEST_CONFIGS:
        validate_config(model_of(plain).schema, plain)


def test_an_ambiguous_float_fails_the_yaml_1_1_check(tmp_path):
    """The check above can fail: ``6e-06`` is read as a string by plain PyYAML and the schema refuses it."""
    from mcdesign.config import ConfigError

    text = (REPO / "configs" / "monospinner_paper.yaml").read_text().replace("6.0e-06", "6e-06")
    assert "6e-06" in text
    (tmp_path / "c.yaml").write_text(text)
    plain = yaml.safe_load(text)
    assert list(_differences(plain, load_yaml(tmp_path / "c.yaml"))) == [
        "vehicle.thrust_coefficient: '6e-06' (YAML 1.1) vs 6e-06"]
    with pytest.raises(ConfigError) as e:
        validate_config(model_of(plain).schema, plain)
    assert e.value.field == "vehicle.thrust_coefficient"
