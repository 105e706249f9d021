"""The numbers README.md and docs/ quote are the numbers of the committed runs (``docs/regenerate.py``).

Every quoted number is marked ``<!--n:KEY-->TEXT<!--/n-->`` in the Markdown source; ``docs/numbers.json`` holds the
text of every key as ``docs/regenerate.py collect`` computed it from the runs under ``docs/runs``. Editing a quoted
number, or a run, without regenerating the other fails here.
"""

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _numbers_module():
    spec = importlib.util.spec_from_file_location("docs_numbers", ROOT / "docs" / "regenerate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


numbers_py = _numbers_module()


def test_every_quoted_number_is_the_runs_number():
    stored = json.loads((ROOT / "docs" / "numbers.json").read_text())
    assert numbers_py.check(stored) == []


def test_the_stored_numbers_are_what_the_committed_runs_give():
    stored = json.loads((ROOT / "docs" / "numbers.json").read_text())
    assert numbers_py.collect() == stored


def test_an_edited_quote_is_caught(tmp_path):
    quoted = numbers_py.quotes()
    assert quoted, "the docs quote no marked number"
    path, key, text = quoted[0]
    edited = tmp_path / path.name
    source = path.read_text()
    edited.write_text(source.replace(f"<!--n:{key}-->{text}<!--/n-->", f"<!--n:{key}-->{text}0<!--/n-->", 1))
    stored = json.loads((ROOT / "docs" / "numbers.json").read_text())
    problems = numbers_py.check(stored, paths=[edited])
    assert any(key in p and "quoted as" in p for p in problems)


def test_every_figure_the_docs_show_is_a_run_figure_and_every_image_is_shown():
    """The images of docs/img are exactly those the docs show, each a copy of its run's file (``FIGURES``)."""
    shown = set()
    for path in numbers_py.QUOTING:
        shown |= set(re.findall(r"img/([A-Za-z0-9_.-]+\.png)", path.read_text()))
    images = {p.name for p in (ROOT / "docs" / "img").iterdir()}
    assert shown - set(numbers_py.FIGURES) == set(), "shown but made by no run"
    assert images == shown, (sorted(images - shown), sorted(shown - images))
    for name in shown:
        source = ROOT / "docs" / "runs" / numbers_py.FIGURES[name]
        assert (ROOT / "docs" / "img" / name).read_bytes() == source.read_bytes(), name


@pytest.mark.parametrize("x, digits, text", [(2.2e-4, 2, "2.2e-4"), (0.058, 2, "0.058"), (4.2e-5, 1, "4e-5"),
                                             (6.1e-26, 1, "6e-26"), (0.11, 2, "0.11"), (1.0, 1, "1")])
def test_number_format(x, digits, text):
    assert numbers_py._g(x, digits) == text
