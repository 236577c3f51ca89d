"""The shared ``browser`` fixture: Debian's headless Chromium through Playwright, one per
test module (registered in tests/conftest.py). Never ``playwright install``."""

from __future__ import annotations

import pytest

CHROMIUM = "/usr/bin/chromium"
"""Debian's Chromium (``apt-get install -y chromium``)."""
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
"""Software WebGL (SwiftShader) and nothing that reaches the network."""


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module's tests (each opens its own pages)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()
