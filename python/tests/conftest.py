"""Shared helpers of the Python package's tests."""

import importlib
import os
import pathlib
import shutil
import subprocess

import pytest


def need(module: str):
    """Imports `module`; skips the test where it is not installed, except under
    `UAV_MARL_REQUIRE_ALL=1` (CI), where a missing library fails the test."""
    if os.environ.get("UAV_MARL_REQUIRE_ALL") == "1":
        return importlib.import_module(module)
    return pytest.importorskip(module)


ROOT = pathlib.Path(__file__).resolve().parents[2]
"""The repository's root."""

SMOKE = ["--config", str(ROOT / "configs" / "smoke.toml"), "--set", "train.log_every_episodes=100"]
"""`uav-marl train` arguments of a seconds-long training (a log row per 100 episodes)."""


def uav_marl_cli(*args) -> str:
    """Runs the `uav-marl` command line through cargo (the build `cargo test --release` made)
    and returns its standard output; skips where cargo is missing, except under
    `UAV_MARL_REQUIRE_ALL=1`."""
    cargo = shutil.which("cargo")
    if cargo is None:
        if os.environ.get("UAV_MARL_REQUIRE_ALL") == "1":
            pytest.fail("cargo is needed to run the trainer")
        pytest.skip("cargo is not installed")
    command = [cargo, "run", "--release", "--quiet", "--bin", "uav-marl", "--", *args]
    return subprocess.run(command, cwd=ROOT, check=True, capture_output=True, text=True).stdout
