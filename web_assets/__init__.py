"""The service's static files (the OpenAPI document, the API page), as package data, so an
installed wheel serves them as a source checkout does.

    import web_assets
    web_assets.read_text("openapi.json")
"""

from __future__ import annotations

import pathlib
from importlib import resources

__all__ = ["directory", "path", "read_text"]


def directory() -> pathlib.Path:
    """This package's folder (a real folder: the server reads its files by path)."""
    root = resources.files(__name__)
    if not isinstance(root, pathlib.Path):
        raise RuntimeError(f"{__name__} must be installed as files on disk, not as {root!r}")
    return root


def path(name: str) -> pathlib.Path:
    """The shipped file ``name``, e.g. ``"openapi.json"``."""
    return directory() / name


def read_text(name: str) -> str:
    """The shipped text file ``name``, decoded as UTF-8."""
    return resources.files(__name__).joinpath(name).read_text(encoding="utf-8")
