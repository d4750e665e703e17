"""Task runners for the sweep's crash handling test (importable by spawned workers): a task of
kind ``crash`` kills its worker process every time, ``flaky`` only the first time (a marker file
in ``out`` remembers), any other kind finishes with no rows."""

from __future__ import annotations

import os
import time


def run(task: dict, out: str) -> dict:
    from difftrans.study.runner import Task

    key = Task(task["kind"], task["params"]).key
    marker = os.path.join(out, f"{key}.crashed")
    if task["kind"] == "crash" or (task["kind"] == "flaky" and not os.path.exists(marker)):
        open(marker, "w").close()
        time.sleep(0.2)
        os._exit(3)  # an abrupt death, as a segfault in a native library
    time.sleep(0.1 * task["params"].get("i", 0))
    return {"key": key, "rows": []}
