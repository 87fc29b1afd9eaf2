"""docs/parity.md's measured section is `parity_tests.report`'s rendering of
benchmarks/parity.json, word for word (`python -m parity_tests.report --render-only` remakes it)."""

from __future__ import annotations

import json

from parity_tests import report


def test_parity_md_holds_the_reports_rendering_of_its_json():
    figures = json.loads((report.ROOT / "benchmarks" / "parity.json").read_text())
    rendered = report.markdown(figures).strip()
    document = (report.ROOT / "docs" / "parity.md").read_text()
    assert rendered in document
    assert "error_growth_open_loop" in rendered  # the per-step table lives in the JSON
