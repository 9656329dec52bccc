"""A process that burns a set share of one core, spread evenly in 10 ms slices: the control arm of `bench wire`'s
viewer comparison (as much CPU as the viewer took, with no viewer connected), to tell the viewer's CPU on a small
machine apart from any cost of the live server to the control loop.

`python -m tools.bench.cpu_load SHARE` runs until killed; `spawn(share)` starts it.
"""

from __future__ import annotations

import subprocess
import sys
import time

SLICE_S = 0.01


def burn(share: float) -> None:
    """Busy for `share` of every `SLICE_S`, asleep for the rest, forever."""
    busy_s = max(0.0, min(1.0, share)) * SLICE_S
    next_slice = time.perf_counter()
    while True:
        end = next_slice + busy_s
        while time.perf_counter() < end:
            pass
        next_slice += SLICE_S
        time.sleep(max(0.0, next_slice - time.perf_counter()))


def spawn(share: float) -> subprocess.Popen:
    """Start a load process taking `share` (0…1) of one core; `stop` it after the run."""
    return subprocess.Popen([sys.executable, "-m", "tools.bench.cpu_load", f"{share:.4f}"])


def stop(process: subprocess.Popen) -> None:
    process.kill()
    process.wait()


if __name__ == "__main__":
    burn(float(sys.argv[1]))
