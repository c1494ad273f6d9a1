"""Energyscapes -> scans with a trained S2L-Net (CPU inference, batch norm folded)."""

from __future__ import annotations

import numpy as np
import torch

from s2l_slam.net.convert import ConvertConfig, range_image_to_scan
from s2l_slam.net.model import S2LNet, fuse_for_inference


# One torch thread: a batch-1 prediction stays fast beside the rest of the graph, while two
# threads fighting the simulator and SLAM for two cores are several times slower.
DEFAULT_THREADS = 1


class Predictor:
    """Callable: (A, R) or (N, A, R) energyscapes in dB -> (ranges, confidences), shaped
    (A,) or (N, A); see s2l_slam.net.convert for the rule."""

    def __init__(self, model: S2LNet, convert: ConvertConfig = ConvertConfig()):
        self.model = fuse_for_inference(model).cpu()
        self.convert = convert

    def probabilities(self, energyscapes: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(energyscapes, dtype=np.float32))
        single = x.ndim == 2
        with torch.inference_mode():
            p = self.model(x[None] if single else x).softmax(dim=-1).numpy()
        return p[0] if single else p

    def __call__(self, energyscapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return range_image_to_scan(self.probabilities(energyscapes), self.convert)
