"""The shipped S2L-Net on a small fixed held-out set: the hand-made evaluation worlds, which the
generator never made and the training record does not hold."""

import dataclasses

import numpy as np
import pytest

from s2l_slam.net.evaluate import evaluate
from s2l_slam.net.weights import SHIPPED_WEIGHTS, convert_config_of, load_weights
from s2l_slam.nodes.predictor_node import PredictorConfig
from s2l_slam.sim.dataset import make_samples, random_poses
from s2l_slam.sim.scenario import SimConfig
from s2l_slam.sim.sonar import Sonar
from s2l_slam.sim.world import default_world_path, load_world, world_hash

WORLDS = default_world_path().parent


@pytest.fixture(scope="module")
def held_out():
    model, training = load_weights(SHIPPED_WEIGHTS)
    seen = {w["hash"] for w in training["training_worlds"] + training["validation_worlds"]}
    rng = np.random.default_rng(11)
    sonar = Sonar(SimConfig().sonar)
    pairs = []
    for name in ("eval_lab", "eval_hall"):
        world = load_world(WORLDS / f"{name}.yaml")
        assert world_hash(world) not in seen
        pairs.append(make_samples(world, random_poses(world, 30, rng), sonar, rng))
    energyscapes, ranges = (np.concatenate([p[i] for p in pairs]) for i in (0, 1))
    return model, convert_config_of(training), energyscapes, ranges


def test_shipped_model_beats_the_baseline_by_the_margin(held_out):
    model, convert, energyscapes, ranges = held_out
    metrics = evaluate(model, energyscapes, ranges, convert, latency_repeats=3)
    assert metrics["baseline_within_10cm"] <= 0.5
    assert metrics["within_10cm"] >= metrics["baseline_within_10cm"] + 0.3


@pytest.mark.parametrize("threshold", [None, PredictorConfig().confidence_threshold])
def test_bfloat16_inference_gets_the_same_beams_right(held_out, threshold):
    """At the fitted threshold and at the predictor node's much higher one, where the bfloat16
    rounding of the logits could matter most."""
    model, convert, energyscapes, ranges = held_out
    if threshold is not None:
        convert = dataclasses.replace(convert, threshold=threshold)
    scores = {
        precision: evaluate(model, energyscapes, ranges, convert, latency_repeats=1,
                            precision=precision)
        for precision in ("float32", "bfloat16")
    }
    assert scores["bfloat16"]["precision"] == "bfloat16"
    for key in ("within_10cm", "detect_recall"):
        assert abs(scores["bfloat16"][key] - scores["float32"][key]) <= 0.01, key
