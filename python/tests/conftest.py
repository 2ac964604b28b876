"""Shared helpers of the Python package's tests."""

import importlib
import os

import pytest


def need(module: str):
    """Imports `module`; skips the test where it is not installed, except under
    `UAV_MARL_REQUIRE_ALL=1` (CI), where a missing library fails the test."""
    if os.environ.get("UAV_MARL_REQUIRE_ALL") == "1":
        return importlib.import_module(module)
    return pytest.importorskip(module)
