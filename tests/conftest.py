"""Shared test set-up: a persistent render/pass cache under .cache/ (CI starts it empty), tiny
scenes, and JAX on the CPU."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("DIFFTRANS_CACHE", str(ROOT / ".cache" / "difftrans-test"))
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# compiled XLA programs persist between local runs (CI starts with an empty cache)
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")


from tests.scenes import tiny  # noqa: E402


@pytest.fixture(scope="session")
def tiny_scene():
    return tiny


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty cache folder for tests of the cache itself."""
    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"
