"""S2L-Net model, loss, weights files and the config mirror."""

import dataclasses
import math
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from safetensors import safe_open
from safetensors.torch import save_file

from s2l_slam.conventions import AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS, RANGE_CLASS_COUNT
from s2l_slam.net.baseline import BaselineConfig
from s2l_slam.net.convert import ConvertConfig
from s2l_slam.net.loss import LossConfig, s2l_loss, target_image
from s2l_slam.net.model import (
    ModelConfig,
    build_model,
    config_by_name,
    fuse_for_inference,
    paper_config,
)
from s2l_slam.net.predict import Predictor, inference_dtype, native_bfloat16
from s2l_slam.net.train import TrainConfig
from s2l_slam.net.weights import load_weights, save_weights

ROOT = Path(__file__).resolve().parents[1]


def energyscapes(n, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).normal(
        -40, 10, (n, AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS)).astype(np.float32))


@pytest.mark.parametrize("name, classes", [("paper", 500), ("improved", 501)])
def test_output_shape_and_softmax(name, classes):
    model = build_model(config_by_name(name, input_offset_db=-40, input_scale_db=10)).eval()
    logits = model(energyscapes(2))
    assert logits.shape == (2, AZIMUTH_COUNT, classes)
    assert torch.allclose(logits.softmax(-1).sum(-1), torch.ones(2, AZIMUTH_COUNT))


def test_wrong_input_shape_is_a_clear_error():
    with pytest.raises(ValueError, match="181, 500"):
        build_model(ModelConfig())(torch.zeros(1, 180, 500))


def test_fused_model_computes_the_same():
    torch.manual_seed(0)
    model = build_model(ModelConfig(input_offset_db=-40, input_scale_db=10))
    model.train()
    model(energyscapes(4))  # gives the batch norms non-trivial running statistics
    model.eval()
    x = energyscapes(1, seed=1)
    with torch.no_grad():
        assert torch.allclose(fuse_for_inference(model)(x), model(x), atol=1e-4)


def test_loss_reductions_by_hand_500_classes():
    logits = torch.zeros(1, 2, RANGE_CLASS_COUNT)  # uniform p = 1/500
    classes = torch.tensor([[7, -1]])  # a return at class 7, then no return
    loss, parts = s2l_loss(logits, classes, LossConfig(smoothing_sigma_bins=0))
    # per-column squared error summed over classes: 1 - 1/500 (return), 500/500^2 (no return)
    assert parts["mse"] == pytest.approx(((1 - 1 / 500) + 1 / 500) / 2)
    # the all-zero no-return column takes no cross-entropy: the mean is over the one return
    assert parts["ce"] == pytest.approx(math.log(500))
    assert float(loss) == pytest.approx(parts["mse"] + parts["ce"])


def test_loss_with_no_return_class():
    logits = torch.zeros(1, 2, RANGE_CLASS_COUNT + 1)
    _, parts = s2l_loss(logits, torch.tensor([[7, -1]]), LossConfig(smoothing_sigma_bins=0))
    assert parts["mse"] == pytest.approx(1 - 1 / 501)
    assert parts["ce"] == pytest.approx(math.log(501))


def test_confident_correct_prediction_has_near_zero_loss():
    logits = torch.full((1, 1, RANGE_CLASS_COUNT), -30.0)
    logits[0, 0, 42] = 30.0
    loss, _ = s2l_loss(logits, torch.tensor([[42]]), LossConfig(smoothing_sigma_bins=0))
    assert float(loss) < 1e-6


def test_smoothed_target():
    target = target_image(torch.tensor([[100, -1]]), RANGE_CLASS_COUNT + 1, sigma_bins=2.0)[0]
    assert float(target[0].sum()) == pytest.approx(1.0)
    assert int(target[0].argmax()) == 100
    assert float(target[0, 98]) == pytest.approx(float(target[0, 102]))
    assert float(target[0, 500]) == 0.0
    assert target[1].tolist() == [0.0] * 500 + [1.0]
    # 500 classes: no return is an all-zero column
    assert float(target_image(torch.tensor([[-1]]), RANGE_CLASS_COUNT, 2.0).sum()) == 0.0


def test_inference_precision_names():
    assert inference_dtype("float32") == torch.float32
    assert inference_dtype("bfloat16") == torch.bfloat16
    assert inference_dtype("auto") == (torch.bfloat16 if native_bfloat16() else torch.float32)
    with pytest.raises(ValueError, match="precision 'half'"):
        inference_dtype("half")


def test_bfloat16_predictor_keeps_the_input_normalisation_in_float32():
    """dB values near the normalisation offset differ by less than bfloat16 resolves at -64;
    the predictor normalises in float32 first, so the two inputs still differ for the network."""
    model = build_model(ModelConfig(input_offset_db=-64.0, input_scale_db=4.0)).eval()
    predictor = Predictor(model, precision="bfloat16")
    a = np.full((AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS), -64.0, np.float32)
    assert torch.tensor(-64.1, dtype=torch.bfloat16) == torch.tensor(-64.0, dtype=torch.bfloat16)
    assert not np.array_equal(predictor.probabilities(a), predictor.probabilities(a - 0.1))


def test_weights_round_trip(tmp_path):
    torch.manual_seed(0)
    model = build_model(paper_config(input_offset_db=-30.0, input_scale_db=7.0)).eval()
    path = tmp_path / "net.safetensors"
    save_weights(path, model, {"epochs": 3, "training_worlds": [{"seed": 5, "hash": "abc"}]})
    loaded, training = load_weights(path)
    assert loaded.config == model.config
    assert training["training_worlds"] == [{"seed": 5, "hash": "abc"}]
    umask = os.umask(0o022)
    try:
        save_weights(path, model)
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644  # readable by others, as any file written
    x = energyscapes(1)
    with torch.no_grad():
        assert torch.equal(loaded(x), model(x))


class _RunsCode:
    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_pickled_code_is_refused(tmp_path):
    marker = tmp_path / "code-ran"
    payload = _RunsCode()
    payload.marker = str(marker)
    path = tmp_path / "evil.safetensors"
    path.write_bytes(pickle.dumps({"state": payload}, protocol=2))
    with pytest.raises(ValueError, match="evil.safetensors"):
        load_weights(path)
    assert not marker.exists()
    # training checkpoints are loaded weights-only, which refuses it too
    checkpoint = tmp_path / "evil.ckpt"
    checkpoint.write_bytes(path.read_bytes())
    with pytest.raises(pickle.UnpicklingError):
        torch.load(checkpoint, weights_only=True)
    assert not marker.exists()


def test_missing_and_incompatible_files_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        load_weights(tmp_path / "nothing.safetensors")
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(ValueError, match="plain.safetensors.*format"):
        load_weights(plain)
    path = tmp_path / "other.safetensors"
    save_weights(path, build_model(paper_config()))
    with safe_open(str(path), framework="pt") as f:
        metadata = f.metadata()
        state = {k: f.get_tensor(k) for k in f.keys() if k != "head.weight"}
    save_file(state, str(path), metadata=metadata)
    with pytest.raises(ValueError, match="other.safetensors.*incompatible"):
        load_weights(path)


def test_yaml_mirrors_the_config_dataclasses():
    mirrored = yaml.safe_load((ROOT / "config" / "net.yaml").read_text())
    defaults = {
        "model": ModelConfig(), "loss": LossConfig(), "convert": ConvertConfig(),
        "baseline": BaselineConfig(), "train": TrainConfig(),
    }
    assert set(mirrored) == set(defaults)
    for section, config in defaults.items():
        expected = {k: list(v) if isinstance(v, tuple) else v
                    for k, v in dataclasses.asdict(config).items()}
        assert mirrored[section] == expected, section
