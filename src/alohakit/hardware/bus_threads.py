"""Serve several arms' buses at once: each arm has its own USB port, so the reads and
writes of one cycle overlap instead of queueing (pyserial releases the GIL while it waits
for a reply). With the 1 ms USB latency timer plus the wire time of every reply, four
arms one after another take most of a 20 ms cycle; side by side they take about one arm's.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable, Sequence
from typing import Any


class BusThreads:
    """A thread per arm: ``map(fn, arms)`` runs ``fn(arm)`` for every arm concurrently and
    returns the results in order.

    Every call is waited for before ``map`` returns or raises (the first error in arm
    order), Ctrl-C included, so no bus is still mid-transaction when the caller's safe
    stop holds the arms.

    Args:
        workers: threads (one per arm of the widest ``map``).
    """

    def __init__(self, workers: int):
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="bus")

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        futures = [self._pool.submit(fn, item) for item in items]
        try:
            concurrent.futures.wait(futures)
        except BaseException:  # Ctrl-C while waiting: let the transactions finish first
            concurrent.futures.wait(futures)
            raise
        return [f.result() for f in futures]

    def close(self) -> None:
        self._pool.shutdown(wait=True)
