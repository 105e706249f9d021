"""The Python API and the CLI are one code path: ``mcdesign.sweep`` returns the Dataset that ``mcdesign sweep``
writes, ``--set`` is ``overrides``, errors name their field, and every command behaves the same for every model."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import yaml

import mcdesign
from mcdesign.cli import main
from mcdesign.registry import MODELS
from mcdesign.results import read_dataset
from tests.conftest import REPO, run_cli

SMOKE = REPO / "tests" / "configs" / "smoke_sat.yaml"


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_api_sweep_equals_the_cli_results_file(tmp_path):
    overrides = ["sweep.seed=3", "control.lqr_costs.position=2.0"]
    ds = mcdesign.sweep(SMOKE, overrides=overrides, progress=False)
    rc, out, err = run_cli(["sweep", SMOKE, "--out", tmp_path, *sum((["--set", o] for o in overrides), [])])
    assert rc == 0, err
    cli = read_dataset(tmp_path / "results.nc")
    assert set(ds.variables) == set(cli.variables)
    for name in ds.variables:
        np.testing.assert_array_equal(ds[name].values, cli[name].values, err_msg=name)
    per_run = ("elapsed_s", "date_created", "command_line", "history", "timing_json")
    assert {k: v for k, v in ds.attrs.items() if k not in per_run} == \
        {k: v for k, v in cli.attrs.items() if k not in per_run}
    assert yaml.safe_load(cli.attrs["config_yaml"])["control"]["lqr_costs"]["position"] == 2.0
    # the override changed the numbers (the LQR weights enter the saturation probability (46)-(54))
    base = mcdesign.sweep(SMOKE, progress=False)
    assert not np.allclose(base["log10_p_sat"].values, ds["log10_p_sat"].values, equal_nan=True)


def test_load_config_fills_defaults_and_is_frozen():
    cfg = mcdesign.load_config(SMOKE, overrides=["sweep.seed=11"])
    assert cfg.model == "monospinner" and cfg.sweep.seed == 11
    with pytest.raises(Exception):
        cfg.sweep.seed = 3  # frozen
    assert mcdesign.load_config(cfg) is cfg


@pytest.mark.parametrize("override,field", [
    ("sweep.sede=3", "sweep.sede"),
    ("sweep.seed=abc", "sweep.seed"),
    ("vehicle.components.points.electronics.position.7=0.1", "vehicle.components.points.electronics.position.7"),
    ("noise.actuator=-1", "noise.actuator"),
    ("nonsense", "nonsense"),
])
def test_set_errors_exit_2_naming_the_key(override, field, tmp_path):
    rc, out, err = run_cli(["analyze", SMOKE, "--json", "--set", override])
    assert rc == 2 and out == ""
    line = _one_error_line(err)
    assert line.startswith("mcdesign: config error: ") and field in line, line


@pytest.mark.parametrize("override,line", [
    ("montecarlo.vehicels=3", "montecarlo.vehicels: unknown key (did you mean vehicles?)"),
    ("vehicle.components.points.motor.mas=0.1",
     "vehicle.components.points.motor.mas: unknown key (did you mean mass?)"),
    ("sweep.chunksize=8", "sweep.chunksize: unknown key (did you mean chunk_size?)"),
])
def test_misspelt_set_key_is_named_with_the_closest_key(override, line):
    rc, out, err = run_cli(["config", "show", SMOKE, "--set", override])
    assert rc == 2 and out == ""
    assert _one_error_line(err) == f"mcdesign: config error: {line}"


def test_misspelt_block_is_named_not_the_missing_one(tmp_path):
    """A misspelt top-level block is the error, not the required block it leaves missing; a key with no close
    match lists the allowed keys."""
    text = SMOKE.read_text()
    assert "\nvehicle:\n" in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("\nvehicle:\n", "\nvehicel:\n"))
    rc, out, err = run_cli(["analyze", bad])
    assert rc == 2 and out == ""
    assert _one_error_line(err) == "mcdesign: config error: vehicel: unknown key (did you mean vehicle?)"
    with pytest.raises(mcdesign.ConfigError) as e:
        mcdesign.load_config(bad)
    assert (e.value.field, e.value.message) == ("vehicel", "unknown key (did you mean vehicle?)")
    with pytest.raises(mcdesign.ConfigError) as e:
        mcdesign.load_config(SMOKE, overrides=["noise.zzz=1"])
    assert e.value.field == "noise.zzz"
    assert e.value.message == "unknown key (allowed: actuator, extra_rate_process_noise, measurement)"


def test_set_reaches_list_entries():
    cfg = mcdesign.load_config(SMOKE, overrides=["vehicle.components.points.electronics.position.0=-0.3"])
    assert cfg.to_dict()["vehicle"]["components"]["points"]["electronics"]["position"][0] == -0.3


def test_version_and_config_commands():
    with pytest.raises(SystemExit) as e, contextlib.redirect_stdout(io.StringIO()) as out:
        main(["--version"])
    assert e.value.code == 0 and out.getvalue().strip() == f"mcdesign {mcdesign.__version__}"
    rc, out, err = run_cli(["config", "show", SMOKE, "--set", "sweep.seed=5"])
    assert rc == 0, err
    shown = yaml.safe_load(out)
    assert shown["sweep"]["seed"] == 5 and "chunk_size" in shown["sweep"]  # defaults filled in
    assert mcdesign.load_config(shown).to_dict() == shown  # the shown config is itself valid and complete
    for name in MODELS:
        rc, out, err = run_cli(["config", "schema", name])
        assert rc == 0, err
        schema = json.loads(out)
        assert schema["type"] == "object" and "model" in schema["properties"]


@pytest.mark.parametrize("argv", [["-q", "config", "show", SMOKE], ["config", "show", SMOKE, "-q"],
                                  ["config", "-q", "show", SMOKE], ["sweep", SMOKE, "--out", "o", "-q"]])
def test_quiet_and_verbose_go_before_or_after_the_command(argv):
    from mcdesign.cli import build_parser

    args = build_parser().parse_args([str(a) for a in argv])
    assert (args.quiet, args.verbose) == (True, False)
    args = build_parser().parse_args([str(a).replace("-q", "-v") for a in argv])
    assert (args.quiet, args.verbose) == (False, True)
    assert build_parser().parse_args([str(a) for a in argv if a != "-q"]).quiet is False
    if argv[0] == "config":
        rc, out, err = run_cli(argv)
        assert rc == 0 and err == "" and yaml.safe_load(out)["model"] == "monospinner"


def test_schema_help_names_every_model():
    with pytest.raises(SystemExit) as e, contextlib.redirect_stdout(io.StringIO()) as out:
        main(["config", "schema", "--help"])
    text = " ".join(out.getvalue().split())
    assert e.value.code == 0 and all(name in text for name in MODELS), text


def test_command_a_model_does_not_offer_is_a_config_error(tmp_path):
    rc, out, err = run_cli(["analyze", REPO / "configs" / "quadrotor_sweep.yaml"])
    assert rc == 2
    assert _one_error_line(err).startswith("mcdesign: config error: model: quadrotor_fritsch has no analyze")


def test_unknown_model(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("model: tricopter\n")
    rc, _, err = run_cli(["sweep", p, "--out", tmp_path / "o"])
    assert rc == 2 and "config error: model:" in _one_error_line(err)


def test_results_carry_the_wall_time_of_every_stage(tmp_path):
    """The breakdown of a sweep's wall time by stage (startup, config, each stage with its compilation, gather,
    dataset) is stored in the results and printed with -v; the file is written before the figures are drawn, so
    the write and the plot appear only in the printed table."""
    rc, out, err = run_cli(["-v", "sweep", SMOKE, "--out", tmp_path])
    assert rc == 0, err
    timing = json.loads(read_dataset(tmp_path / "results.nc").attrs["timing_json"])
    for stage in ("startup", "config", "design", "gather", "dataset"):
        assert stage in timing, timing
        assert timing[stage]["wall_s"] >= 0 and timing[stage]["compile_s"] >= 0
    assert "plot" not in timing and "write" not in timing
    assert timing["design"]["compile_s"] <= timing["design"]["wall_s"] + 1e-6
    table = err[err.index("wall time by stage"):]
    assert all(f"  {stage} " in table for stage in ("design", "write", "plot")), table


def _properties(schema: dict):
    """``(block, key, property)`` of every property of a JSON Schema and of its ``$defs`` (each block once)."""
    blocks = {"<top>": schema, **schema.get("$defs", {})}
    for block, node in blocks.items():
        for key, prop in node.get("properties", {}).items():
            yield block, key, prop


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_schema_property_has_a_description_and_units(name):
    """Every key of every model's config (its blocks in ``$defs`` included) carries a description and units."""
    schema = MODELS[name].schema.model_json_schema()
    props = list(_properties(schema))
    assert len(props) > 50 and len({b for b, _, _ in props}) > 5  # the walk reached the nested blocks
    refs = {p.get("$ref", "").rpartition("/")[2] for _, _, p in props} - {""}
    assert refs <= set(schema["$defs"]), refs - set(schema["$defs"])
    bad = [f"{block}.{key}" for block, key, prop in props
           if not str(prop.get("description", "")).strip() or not str(prop.get("units", "")).strip()]
    assert not bad, bad
