"""Energyscapes asked for ahead of time, computed in a process of their own.

The sonar is the simulator's heaviest part (most of a simulator tick). The simulator asks for
the energyscape of its next LiDAR tick before it publishes the current one, so that on a
second core the sonar runs while the predictor and the SLAM work on the tick before. One
process owns the sonar and its noise stream and answers the requests in order, so the
energyscapes are those of `Sonar.energyscape` called in the same order in one process, to the
bit.

The worker is `python -m s2l_slam.sim.sonar_worker`, spoken to over its stdin and stdout: a
JSON line (the sonar's config, the noise seed, the number of wall segments) and the segments
as float64, then per request a sonar pose (3 float64) in, an energyscape (float32, C order)
out. Plain bytes: nothing is unpickled, and the caller's main script is not run again (as
multiprocessing's spawn would).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections import deque

import numpy as np

from s2l_slam.config import as_dict, from_dict
from s2l_slam.sim.sonar import Sonar, SonarConfig, sonar_metadata


class SonarWorkerError(RuntimeError):
    pass


class SonarWorker:
    """`request(pose)` asks for the energyscape at a sonar pose in the world of `segments`,
    its noise drawn from one generator seeded with `noise_seed`; `receive()` returns the
    energyscapes in the order asked for. With `separate_process` false they are computed in
    this thread, at the request."""

    def __init__(self, config: SonarConfig, segments: np.ndarray, noise_seed: list[int],
                 separate_process: bool = True):
        self.metadata = sonar_metadata(config)
        self._shape = (self.metadata.axes.azimuth_count, self.metadata.axes.range_count)
        segments = np.ascontiguousarray(segments, dtype=np.float64).reshape(-1, 4)
        self._process = None
        if separate_process:
            self._process = subprocess.Popen([sys.executable, "-m", __name__],
                                             stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            header = {"config": as_dict(config), "noise_seed": list(noise_seed), "segments": len(segments)}
            self._send(json.dumps(header).encode() + b"\n" + segments.tobytes())
        else:
            self._sonar = Sonar(config)
            self._segments = segments
            self._rng = np.random.default_rng(noise_seed)
            self._done: deque[np.ndarray] = deque()

    def request(self, pose) -> None:
        pose = np.asarray(pose, dtype=np.float64)
        if self._process is None:
            self._done.append(self._sonar.energyscape(self._segments, pose, self._rng))
        else:
            self._send(pose.tobytes())

    def receive(self) -> np.ndarray:
        if self._process is None:
            return self._done.popleft()
        size = int(np.prod(self._shape)) * 4
        data = self._process.stdout.read(size)
        if len(data) != size:
            raise self._stopped()
        return np.frombuffer(data, dtype=np.float32).reshape(self._shape).copy()

    def _send(self, data: bytes) -> None:
        try:
            self._process.stdin.write(data)
            self._process.stdin.flush()
        except BrokenPipeError:
            raise self._stopped() from None

    def _stopped(self) -> SonarWorkerError:
        return SonarWorkerError(f"the sonar worker process stopped (exit code {self._process.wait()})")

    def close(self) -> None:
        if self._process is not None:
            # Its only state is the energyscape asked for ahead, which nobody will read.
            self._process.terminate()
            self._process.wait()
            for stream in (self._process.stdin, self._process.stdout):
                try:
                    stream.close()
                except BrokenPipeError:
                    pass
            self._process = None


def _serve(stdin, stdout) -> None:
    header = json.loads(stdin.readline())
    sonar = Sonar(from_dict(SonarConfig, header["config"], "sonar worker"))
    segments = np.frombuffer(stdin.read(header["segments"] * 32), dtype=np.float64).reshape(-1, 4)
    rng = np.random.default_rng(header["noise_seed"])
    while len(request := stdin.read(24)) == 24:
        stdout.write(sonar.energyscape(segments, np.frombuffer(request, dtype=np.float64), rng).tobytes())
        stdout.flush()


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        _serve(sys.stdin.buffer, sys.stdout.buffer)
    except BrokenPipeError:  # the parent has gone
        pass
