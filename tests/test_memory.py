"""Memory a large frame leaves behind: the kernels keep scratch buffers between calls, within a
budget, so one frame of a whole recording must not leave the process holding memory in
proportion to the recording."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs /proc/self/statm (Linux) to read the resident size")

# Run in a fresh interpreter, so that no other test's allocations blur the resident size.
SCRIPT = """
import numpy as np
from megaevent import frames
from megaevent.events import EVENT_DTYPE

def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 2**20

n, w, h = 32_000_000, 1280, 720
# Raster sweeps of the whole sensor, in time order: the dense, banded paths of every frame.
# Built field by field from small tiles, since faulting in big temporaries is slow here.
ev = np.empty(n, EVENT_DTYPE)
sweeps = -(-n // (w * h))
ev["x"] = np.tile((np.arange(w * h) % w).astype(np.uint16), sweeps)[:n]
ev["y"] = np.tile((np.arange(w * h) // w).astype(np.uint16), sweeps)[:n]
t = np.arange(n)
t //= 4
ev["t"] = t
ev["p"] = np.tile(np.array([1, 0, 0], np.int8), -(-n // 3))[:n]
del t
small = ev[:100_000].copy()
for rep in ("accumulate", "exp_timesurface", "voxel"):
    frames.render(small, (w, h), representation=rep)  # the scratch a small frame keeps
before = rss_mb()
for rep in ("accumulate", "exp_timesurface", "voxel"):
    frames.render(ev, (w, h), representation=rep)
print(rss_mb() - before)
"""


def test_a_frame_of_many_events_leaves_no_memory_in_proportion_to_them():
    # 32 M events file 64 MB of keys and 256 MB of timestamps; the pools keep at most 160 MB.
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True)
    grown_mb = float(out.stdout.strip().splitlines()[-1])
    assert grown_mb < 280, f"the process grew {grown_mb:.0f} MB after its large frames were returned"
