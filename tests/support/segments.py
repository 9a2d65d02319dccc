"""The bench DBC with other bus segments: another ``BenchSegment`` definition and codes."""

from __future__ import annotations

import re
from pathlib import Path

from bench.paths import default_dbc_path

NODES = ("Driver", "Plant", "BrakeUnit", "Estimator", "Gateway", "Recorder")
#: a third segment carrying only what is on every one (the gateway's and the recorder's)
THREE = '"plant","vehicle","train","both"'


def dbc_with_segments(path: Path, enum: str, codes: dict[str, int]) -> Path:
    """Write to ``path`` the bench DBC whose segments are ``enum`` (the ENUM's values, as
    DBC text) with these nodes' codes changed; the path."""
    text = default_dbc_path().read_text()
    old = 'BA_DEF_ BU_ "BenchSegment" ENUM "plant","vehicle","both";'
    assert old in text
    text = text.replace(old, f'BA_DEF_ BU_ "BenchSegment" ENUM {enum};')
    for node, code in codes.items():
        text, n = re.subn(rf'(BA_ "BenchSegment" BU_ {node}) \d+;', rf"\1 {code};", text)
        assert n == 1, node
    path.write_text(text)
    return path
