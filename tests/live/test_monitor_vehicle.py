"""Which vehicle the page is drawn for: a recorded run's own, from its manifest."""

from __future__ import annotations

import json
from pathlib import Path

from bench.cli.monitor import _run_vehicle


def test_a_played_back_run_is_drawn_for_its_own_vehicle(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text(json.dumps({"scenario": {"vehicle": "tram_car"}}))
    assert _run_vehicle(tmp_path) == "tram_car"


def test_a_run_without_a_readable_manifest_falls_back_to_the_default(tmp_path: Path) -> None:
    assert _run_vehicle(None) is None
    assert _run_vehicle(tmp_path) is None  # no manifest
    (tmp_path / "manifest.json").write_text("{not json")
    assert _run_vehicle(tmp_path) is None
    (tmp_path / "manifest.json").write_text(json.dumps({"scenario": ["C1"]}))
    assert _run_vehicle(tmp_path) is None
