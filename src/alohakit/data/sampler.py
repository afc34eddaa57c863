"""The training batch order: batches that depend only on (seed, step), so a resumed run
draws exactly the batches of one that never stopped, and ranks share each global batch."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class StepBatchSampler(Sampler[list[int]]):
    """Batches of flat sample indices that depend only on (seed, step).

    The samples of step s are the global positions s*B .. s*B+B-1 of an endless sequence of
    epochs, each epoch a permutation of all N timesteps drawn from a generator seeded with
    (seed, epoch). So every timestep is drawn once per epoch (uniform over timesteps),
    resuming at step s draws exactly the batches an uninterrupted run would, and rank r of
    a world of W processes takes its own contiguous B/W share of each global batch.

    Args:
        num_samples: N, the dataset length.
        batch_size: B, the global batch size (all ranks together).
        seed: Data-order seed.
        start_step: First step to draw.
        steps: Number of steps to draw (None: endless).
        rank: This process's rank.
        world_size: Number of processes; must divide B.
    """

    def __init__(
        self,
        num_samples: int,
        batch_size: int,
        seed: int,
        start_step: int = 0,
        steps: int | None = None,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if num_samples < 1:
            raise ValueError("StepBatchSampler needs at least one sample")
        if batch_size % world_size:
            raise ValueError(
                f"batch size {batch_size} is not divisible by the {world_size} processes; "
                f"pass --batch-size a multiple of {world_size}"
            )
        self.num_samples, self.batch_size, self.seed = num_samples, batch_size, seed
        self.start_step, self.steps = start_step, steps
        self.rank, self.world_size = rank, world_size
        self._epoch = -1
        self._perm: torch.Tensor | None = None

    def _permutation(self, epoch: int) -> torch.Tensor:
        if epoch != self._epoch:
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            self._perm = torch.randperm(self.num_samples, generator=gen)
            self._epoch = epoch
        return self._perm

    def global_batch(self, step: int) -> list[int]:
        """The B flat indices of step `step`, for all ranks together."""
        out = []
        for pos in range(step * self.batch_size, (step + 1) * self.batch_size):
            epoch, offset = divmod(pos, self.num_samples)
            out.append(int(self._permutation(epoch)[offset]))
        return out

    def __iter__(self) -> Iterator[list[int]]:
        share = self.batch_size // self.world_size
        step = self.start_step
        while self.steps is None or step < self.start_step + self.steps:
            batch = self.global_batch(step)
            yield batch[self.rank * share:(self.rank + 1) * share]
            step += 1

    def __len__(self) -> int:
        if self.steps is None:
            raise TypeError("an endless StepBatchSampler has no length")
        return self.steps
