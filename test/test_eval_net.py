"""s2l eval-net: metrics with the baseline beside them; a world the model trained on is refused."""

import json

import torch

from s2l_slam.cli import main as s2l
from s2l_slam.net.model import build_model, improved_config
from s2l_slam.net.weights import save_weights
from s2l_slam.sim.world import default_world_path, load_world, world_hash


def tiny_model(path, training):
    torch.manual_seed(0)
    save_weights(path, build_model(improved_config(channels=(4, 6), input_offset_db=-60, input_scale_db=10)), training)
    return path


def test_eval_net_reports_model_and_baseline_metrics(tmp_path):
    model = tiny_model(tmp_path / "m.safetensors", {"training_worlds": [], "validation_worlds": []})
    out = tmp_path / "eval.json"
    assert s2l(["eval-net", "--model", str(model), "--random-worlds", "1", "--samples", "4", "--seed", "3",
                "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["samples"] == 4
    scored = ("within_5cm", "within_10cm", "mae_m", "detect_f1", "detect_mcc", "no_return_recall", "chamfer_m")
    assert all(key in report and f"baseline_{key}" in report for key in scored)
    assert report["latency_ms_p50"] > 0 and report["latency_ms_p99"] >= report["latency_ms_p50"]
    # at the predictor node's threshold instead of the fitted one
    assert s2l(["eval-net", "--model", str(model), "--random-worlds", "1", "--samples", "4", "--seed", "3",
                "--confidence-threshold", "0.95", "--json", str(out)]) == 0
    sure = json.loads(out.read_text())
    assert sure["confidence_threshold"] == 0.95 != report["confidence_threshold"]
    assert sure["unsure_fraction"] >= report["unsure_fraction"]


def test_eval_net_refuses_a_world_the_model_was_trained_on(tmp_path, capsys):
    office = load_world(default_world_path())
    model = tiny_model(tmp_path / "m.safetensors", {"training_worlds": [{"seed": 0, "hash": world_hash(office)}]})
    code = s2l(["eval-net", "--model", str(model), "--world", str(default_world_path()), "--samples", "4",
                "--json", str(tmp_path / "eval.json")])
    assert code == 2 and "was used to train" in capsys.readouterr().err
    assert not (tmp_path / "eval.json").exists()



def test_eval_net_refuses_to_write_its_report_over_an_input(tmp_path, capsys):
    model = tiny_model(tmp_path / "m.safetensors", {"training_worlds": [], "validation_worlds": []})
    kept = model.read_bytes()
    code = s2l(["eval-net", "--model", str(model), "--random-worlds", "1", "--samples", "4", "--seed", "3",
                "--json", str(model)])
    assert code == 2 and "is one of the inputs" in capsys.readouterr().err and model.read_bytes() == kept
