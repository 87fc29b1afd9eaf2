"""`scripts/feasibility.py`: its tables from the committed figures, a small JAX part, and its
one-line refusals (the checks themselves: tests/test_feasibility.py and
tests/test_layout_feasibility.py)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_script():
    spec = importlib.util.spec_from_file_location("feasibility", ROOT / "scripts" /
                                                  "feasibility.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reference_tables_are_the_committed_figures():
    """results/feasibility.md is the script's rendering of results/feasibility.json."""
    figures = json.loads((ROOT / "results" / "feasibility.json").read_text())
    expected = (ROOT / "results" / "feasibility.md").read_text()
    assert load_script().markdown(figures) == expected


def test_a_layout_part_merges_into_the_previous_rows(tmp_path):
    out = tmp_path / "layouts.json"
    out.write_text(json.dumps({"date": "earlier", "layouts": {"dense": {"vehicles": 13}}}))
    report = load_script().main(["--layouts", "paper", "--parts", "sender", "--starts", "2",
                                 "--layouts-out", str(out)])
    row = report["layouts"]["paper"]
    assert row["starts"] == 2 and len(row["sender_crash_rate"]) == 10
    assert all(0.0 <= rate <= 1.0 for rate in row["sender_crash_rate"].values())
    written = json.loads(out.read_text())
    assert written["layouts"]["dense"] == {"vehicles": 13}  # a layout not rerun is kept
    assert written["layouts"]["paper"]["dates"]["sender"] == report["date"]


@pytest.mark.parametrize("argv, message", [
    (["--layouts", "nowhere"], "unknown layout 'nowhere'"),
    (["--layouts", "dense", "--parts", "reference"], "the reference part checks the paper's"),
    (["--starts", "0"], "--starts must be at least 1"),
])
def test_bad_arguments_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        load_script().main(argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_the_default_parts_are_the_layouts_own(tmp_path, monkeypatch):
    """Without --parts a layout other than the paper's runs its JAX parts, not `reference`."""
    script = load_script()
    ran = []
    monkeypatch.setattr(script, "reference_figures", lambda args: ran.append("reference"))
    monkeypatch.setattr(script, "layout_rows", lambda args, names, parts: ran.extend(parts))
    script.main(["--layouts", "dense"])
    assert ran == list(script.LAYOUT_PARTS)
    ran.clear()
    script.main([])
    assert ran == ["reference", *script.LAYOUT_PARTS]
