"""A per-point deadline inside a sweep worker: stop a point that runs too long, without the worker.

Dask runs a task in a worker thread, where signals cannot reach it. At the deadline the watchdog
raises PointTimeout in that thread (CPython's PyThreadState_SetAsyncExc: delivered at the next
bytecode, so any Python loop stops). A point stuck inside C code never sees it; if it is still
running HARD_AFTER_S later the watchdog ends the whole worker process, and Dask's nanny starts a new
one (the sweep lets Dask retry such a point once, then records it as a failed row).
"""

from __future__ import annotations

import ctypes
import logging
import os
import threading
from contextlib import contextmanager
from typing import Iterator

log = logging.getLogger("quadsitl.sweep")
HARD_AFTER_S = 30.0
WORKER_EXIT_CODE = 70


class PointTimeout(BaseException):
    """Raised in a point's thread at its deadline (a BaseException: `except Exception` does not swallow it)."""


def _raise_in(thread_id: int, exc: type[BaseException] | None) -> None:
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_id), ctypes.py_object(exc) if exc else None)


@contextmanager
def deadline(seconds: float, hard_after_s: float = HARD_AFTER_S) -> Iterator[None]:
    """Run the block with a deadline: PointTimeout in this thread after `seconds`, the process ended if the
    block is still running `hard_after_s` after that."""
    target = threading.get_ident()
    lock = threading.Lock()
    state = {"finished": False, "fired": False}
    finished = threading.Event()

    def watch() -> None:
        if finished.wait(seconds):
            return
        with lock:
            if state["finished"]:
                return
            state["fired"] = True
            _raise_in(target, PointTimeout)
        if finished.wait(hard_after_s):
            return
        log.error("a sweep point is still running %.0f s after its deadline (stuck outside Python): "
                  "ending this worker process", hard_after_s)
        logging.shutdown()
        os._exit(WORKER_EXIT_CODE)

    watcher = threading.Thread(target=watch, name="point-deadline", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        with lock:
            state["finished"] = True
            if state["fired"]:
                _raise_in(target, None)  # not yet delivered (the block ended first): cancel it
        finished.set()
