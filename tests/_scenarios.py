"""Access to the paper's scenarios.

The canonical copies live in ``../shared/scenarios`` beside the repository (as laid for CI);
``tests/scenarios/`` holds the same files so a clone anywhere else still runs the tests.
"""

from __future__ import annotations

import json
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
_SHARED = (ROOT.parent / "shared" / "scenarios").resolve()
_VENDORED = ROOT / "tests" / "scenarios"
SCENARIOS = pathlib.Path(
    os.environ.get("CMD_PLANNER_SCENARIOS") or (_SHARED if _SHARED.is_dir() else _VENDORED)
)


def scenario(name: str) -> dict:
    """The scenario file ``name`` (without .json), whole."""
    return json.loads((SCENARIOS / f"{name}.json").read_text())


def request(name: str) -> dict:
    """The scenario's request member."""
    return scenario(name)["request"]
