"""Access to the paper's scenarios.

The files are in ``tests/scenarios/`` (docs/conventions.md §7); ``CMD_PLANNER_SCENARIOS``
points elsewhere.
"""

from __future__ import annotations

import json
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENARIOS = pathlib.Path(os.environ.get("CMD_PLANNER_SCENARIOS") or ROOT / "tests" / "scenarios")


def scenario(name: str) -> dict:
    """The scenario file ``name`` (without .json), whole."""
    return json.loads((SCENARIOS / f"{name}.json").read_text())


def request(name: str) -> dict:
    """The scenario's request member."""
    return scenario(name)["request"]
