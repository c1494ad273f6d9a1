"""Energyscapes -> scans with a trained S2L-Net (CPU inference, batch norm folded, in bfloat16
where the CPU computes it natively)."""

from __future__ import annotations

import numpy as np
import torch

from s2l_slam.net.convert import ConvertConfig, range_image_to_scan
from s2l_slam.net.model import S2LNet, fuse_for_inference


# One torch thread: a batch-1 prediction stays fast beside the rest of the graph, while two
# threads fighting the simulator and SLAM for two cores are several times slower.
DEFAULT_THREADS = 1

PRECISIONS = ("auto", "float32", "bfloat16")


def native_bfloat16() -> bool:
    """Whether this CPU has bfloat16 arithmetic (AVX512-BF16 or AMX). There a bfloat16 S2L-Net
    takes about 60 % of the float32 time and gets the same beams right (docs/MODEL_CARD.md);
    elsewhere torch emulates bfloat16, which is slower than float32."""
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")  # torch >= 2.1
    return any(getattr(torch.cpu, probe, lambda: False)() for probe in probes)


def resolved_precision(precision: str) -> str:
    """float32 or bfloat16 for a precision name; "auto" is bfloat16 on CPUs with native
    bfloat16."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: choose one of {', '.join(PRECISIONS)}")
    if precision == "auto":
        return "bfloat16" if native_bfloat16() else "float32"
    return precision


def inference_dtype(precision: str) -> torch.dtype:
    """torch dtype of a precision name (see resolved_precision)."""
    return getattr(torch, resolved_precision(precision))


class Predictor:
    """Callable: (A, R) or (N, A, R) energyscapes in dB -> (ranges, confidences), shaped
    (A,) or (N, A); see s2l_slam.net.convert for the rule. The network runs in `precision`
    (see inference_dtype); the input normalisation and the softmax stay in float32 (the logits
    carry bfloat16's rounding: about 8 % of the beams move by a bin or two, and the within_10cm
    score does not change, docs/MODEL_CARD.md)."""

    def __init__(self, model: S2LNet, convert: ConvertConfig = ConvertConfig(),
                 precision: str = "auto"):
        self.precision = resolved_precision(precision)
        self.dtype = getattr(torch, self.precision)
        # channels-last: the folded input already is, and oneDNN's convolutions prefer it
        self.model = fuse_for_inference(model).cpu().to(self.dtype).to(
            memory_format=torch.channels_last)
        self.convert = convert

    def probabilities(self, energyscapes: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(energyscapes, dtype=np.float32))
        single = x.ndim == 2
        with torch.inference_mode():
            p = self.model(x[None] if single else x).float().softmax(dim=-1).numpy()
        return p[0] if single else p

    def __call__(self, energyscapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return range_image_to_scan(self.probabilities(energyscapes), self.convert)
