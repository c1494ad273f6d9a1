"""Benchmark: writing and reading energyscape-sized CDR messages in an MCAP bag (zstd)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from s2l_slam import conventions
from s2l_slam.bag.io import BagWriter, read_bag


def run(quick: bool = False) -> dict:
    n = 50 if quick else 300
    rng = np.random.default_rng(0)
    # an energyscape's size and roughly its entropy: smooth dB values, quantised
    image = np.round(rng.normal(-40, 5, conventions.AZIMUTH_COUNT * conventions.ENERGYSCAPE_RANGE_BINS), 2)
    payload = image.astype(np.float32).tobytes()
    write_ms = []
    with tempfile.TemporaryDirectory() as tmp:
        writer = BagWriter(Path(tmp) / "bench")
        writer.add_topic("/bench", "std_msgs/msg/String")
        for i in range(n):
            t0 = time.perf_counter()
            writer.write("/bench", i, payload)
            write_ms.append((time.perf_counter() - t0) * 1e3)
        writer.close()
        t0 = time.perf_counter()
        count = sum(1 for _ in read_bag(Path(tmp) / "bench"))
        read_ms = (time.perf_counter() - t0) * 1e3 / max(count, 1)
    return {"write": write_ms, "read": [read_ms]}
