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


# The order files run in (`make test`: pytest-xdist `--dist loadfile --no-loadscope-reorder`, the
# workers pull one file at a time in this order). xdist's own reorder (most tests first) ran the
# files with few but long tests last: the shared quick sweep (~170 s cold) then started near the
# end, and the notebook tests sat waiting for it with one worker idle (a 14.4 min suite, 7 of
# them in its last tenth). The files whose module fixtures take minutes now start first, so that
# the other worker runs the rest meanwhile; the quick sweep's second consumer runs last.
FIRST = ("tests/study/test_study.py", "tests/test_bench.py")
LAST = ("tests/test_notebooks.py",)


def pytest_collection_modifyitems(config, items):
    from collections import Counter

    def file_of(item):
        return item.nodeid.split("::")[0]

    count = Counter(file_of(it) for it in items)

    def rank(item):
        f = file_of(item)
        if f in FIRST:
            return (0, FIRST.index(f), f)
        if f in LAST:
            return (2, LAST.index(f), f)
        return (1, -count[f], f)  # then xdist's default: the files with the most tests first

    items.sort(key=rank)  # stable: the tests of a file keep their order
