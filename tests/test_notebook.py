"""The design-study notebook runs end to end on small grids (executed with nbclient)."""

from pathlib import Path

import nbformat
import pytest
import xarray as xr
from nbclient import NotebookClient

pytestmark = pytest.mark.slow  # end to end: run by .ci/run after the README's command

ROOT = Path(__file__).resolve().parents[1]


def test_notebook_executes(tmp_path, monkeypatch):
    monkeypatch.setenv("MCDESIGN_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MCDESIGN_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(ROOT / "notebooks" / "design_study.ipynb", as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    for name in ("study/fig6_saturation.png", "study/fig7_montecarlo.png", "study/results.nc", "maps.png",
                 "fig8_step.png"):
        assert (tmp_path / name).exists(), name
    with xr.open_dataset(tmp_path / "study" / "results.nc") as ds:  # the default montecarlo.implementation: auto
        assert ds.attrs["montecarlo_implementation"] == "fused"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
