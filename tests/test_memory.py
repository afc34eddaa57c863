"""keep_freed_memory: freed big buffers are reused without new page faults (counted, not timed)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

import pytest

# A step that allocates, touches and frees a 64 MiB and a 16 MiB tensor, repeated as a
# training loop repeats its steps; the minor page faults of each of the last ten steps are
# counted (the heap takes a few steps to hold the pattern, and a small allocation of the
# interpreter landing in the freed block can make the heap grow once more later).
SCRIPT = """
import json, sys
import torch
from alohakit.memory import keep_freed_memory, minor_page_faults
applied = keep_freed_memory() if sys.argv[1] == "keep" else False
def step():
    big, small = torch.ones(16 * 2**20), torch.ones(4 * 2**20)  # float32: 64 and 16 MiB
    return float(big[0] + small[0])
for _ in range(7):
    step()
faults = []
for _ in range(10):
    before = minor_page_faults()
    step()
    faults.append(minor_page_faults() - before)
print(json.dumps({"applied": applied, "faults": faults}))
"""


def _faults(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt and these fault counts are glibc/Linux")
def test_freed_big_buffers_are_reused_without_page_faults():
    default, kept = _faults("default"), _faults("keep")
    typical_default, typical_kept = statistics.median(default["faults"]), statistics.median(kept["faults"])
    if typical_default < 1000:
        pytest.skip(f"glibc's defaults fault only {typical_default} times a step here (huge pages?): "
                    f"nothing to save")
    assert kept["applied"]
    # By default the 64 MiB buffer is a fresh mapping each step: 16384 pages of 4 KiB that
    # fault on first touch. Kept in the heap, the same pages serve every step: the typical
    # step faults almost nothing, and so do most steps.
    assert typical_kept < typical_default / 20, (default, kept)
    assert sum(kept["faults"]) < sum(default["faults"]) / 4, (default, kept)
