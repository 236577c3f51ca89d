"""Access to the paper's scenarios in ../shared/scenarios (as laid next to the repository)."""

from __future__ import annotations

import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENARIOS = (ROOT.parent / "shared" / "scenarios").resolve()


def scenario(name: str) -> dict:
    """The scenario file ``name`` (without .json), whole."""
    return json.loads((SCENARIOS / f"{name}.json").read_text())


def request(name: str) -> dict:
    """The scenario's request member."""
    return scenario(name)["request"]
