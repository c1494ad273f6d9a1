"""`s2l bench --model`: the network benchmarks time the given weights; a bad file is refused first."""

import json

from s2l_slam.cli import main as s2l
from s2l_slam.net.model import parameter_count
from s2l_slam.net.weights import load_weights
from test_eval_net import tiny_model


def test_bench_times_the_given_weights(tmp_path):
    model = tiny_model(tmp_path / "m.safetensors", {})
    out = tmp_path / "bench.json"
    assert s2l(["bench", "--only", "net", "--quick", "--model", str(model), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["net.parameters"] == parameter_count(load_weights(model)[0])
    assert report["net.predict_ms.p50"] > 0


def test_bench_refuses_a_missing_weights_file_before_running(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert s2l(["bench", "--only", "net", "--quick", "--model", str(tmp_path / "none.safetensors"),
                "--json", str(out)]) == 2
    assert "no S2L-Net weights file" in capsys.readouterr().err and not out.exists()
