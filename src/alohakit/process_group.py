"""This process's place in a torchrun job, and how a stop request (Ctrl-C, SIGTERM)
reaches every rank at a step boundary: the trainer's process plumbing."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as torch_dist


@dataclass
class Dist:
    """This process's place in a torchrun job (world_size 1 without torchrun)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1

    @classmethod
    def from_env(cls) -> Dist:
        env = os.environ
        return cls(int(env.get("RANK", 0)), int(env.get("WORLD_SIZE", 1)), int(env.get("LOCAL_RANK", 0)),
                   int(env.get("LOCAL_WORLD_SIZE", env.get("WORLD_SIZE", 1))))

    @property
    def main(self) -> bool:
        return self.rank == 0

    def all_mean(self, x: torch.Tensor) -> torch.Tensor:
        if self.world_size > 1:
            torch_dist.all_reduce(x)
            x = x / self.world_size
        return x


class StopRequest:
    """Ctrl-C (SIGINT) or SIGTERM (torchrun passes Ctrl-C on as SIGTERM; clusters preempt
    with it) sets a flag that the loop reads after a finished step, so the saved state is a
    consistent step boundary; a second signal interrupts at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopRequest:
        try:
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        except ValueError:  # not the main thread: signals cannot reach us anyway
            self._previous = {}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def ignore_stop_signals(worker_id: int) -> None:
    # Ctrl-C reaches the whole process group: a worker killed by it would make the main
    # process fail on its next batch before it could save. The main process decides.
    for s in StopRequest.SIGNALS:
        signal.signal(s, signal.SIG_IGN)


def stop_now(stop: StopRequest, dist: Dist, device: torch.device, step: int, log_every: int) -> bool:
    """Whether Ctrl-C was pressed; under DDP all ranks agree, checked at log steps only."""
    if dist.world_size == 1:
        return stop.requested
    if step % log_every:
        return False
    flag = torch.tensor([float(stop.requested)], device=device)
    torch_dist.all_reduce(flag)
    return bool(flag.item())
