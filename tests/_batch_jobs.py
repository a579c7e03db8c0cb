"""Job functions for tests/test_batch.py, importable by the workers by name."""

from __future__ import annotations

import os
import signal
from pathlib import Path


def square(index: int, kill_at: int | None = None, marker_dir: str | None = None) -> dict:
    """``index**2``; row ``kill_at`` kills its own worker, as the OOM killer would.

    With ``marker_dir`` the kill happens once (the first run leaves a
    marker): a worker killed by something else than its own problem.
    """
    if index == kill_at:
        marker = None if marker_dir is None else Path(marker_dir) / f"{index}.killed"
        if marker is None or not marker.exists():
            if marker is not None:
                marker.write_text("killed once")
            os.kill(os.getpid(), signal.SIGKILL)
    return {"status": "ok", "value": index * index}


def raising(index: int) -> dict:
    """Every kind of exception a problem may throw, by row."""
    if index == 1:
        raise SystemExit(3)
    if index == 2:
        raise MemoryError("out of memory")
    if index == 3:
        return ["not", "a", "dict"]  # type: ignore[return-value]
    return {"status": "ok", "value": index}


def threads(index: int) -> dict:
    """The thread limits a job runs with."""
    from threadpoolctl import threadpool_info

    from scgp_robust.pairwise import pairwise_threads

    return {"status": "ok", "pairwise": pairwise_threads(),
            "libraries": sorted({(i["user_api"], i["num_threads"]) for i in threadpool_info()})}
