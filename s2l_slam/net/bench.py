"""`s2l bench` entry for S2L-Net: predict_ms, one energyscape (batch 1) -> scan on the CPU with
the predictor node's thread count and precision, the shipped model or the given weights."""

from __future__ import annotations

import numpy as np
import torch

from s2l_slam.bench import timed
from s2l_slam.conventions import AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS
from s2l_slam.net.model import parameter_count
from s2l_slam.net.predict import DEFAULT_THREADS, Predictor
from s2l_slam.net.weights import SHIPPED_WEIGHTS, load_weights


def run(quick: bool = False, model=None) -> dict:
    torch.set_num_threads(DEFAULT_THREADS)
    model = load_weights(model or SHIPPED_WEIGHTS)[0]
    predictor = Predictor(model)
    energyscape = np.random.default_rng(0).normal(
        -40.0, 10.0, (AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS)).astype(np.float32)
    samples = timed(lambda: predictor(energyscape), repeats=20 if quick else 200, warmup=5)
    return {"predict": samples, "parameters": float(parameter_count(model)),
            "bfloat16": float(predictor.precision == "bfloat16")}
