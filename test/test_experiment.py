"""s2l experiment: metrics.json in the issue's shape, the figure, finished runs reused, and a
warning where S2L-Net runs on a world it was trained on."""

import json

import numpy as np
import pytest

from s2l_slam.cli import main as s2l
from s2l_slam.sim.world import default_world_path, load_world, world_hash
from test_eval_net import tiny_model


def test_experiment_writes_metrics_per_configuration_and_seed_and_reuses_finished_runs(tmp_path, capsys):
    office = load_world(default_world_path())
    model = tiny_model(tmp_path / "m.safetensors", {"training_worlds": [{"seed": 0, "hash": world_hash(office)}]})
    out = tmp_path / "exp"
    args = ["experiment", "--seeds", "0,1", "--configs", "lidar_clean", "s2l_smoke", "--max-steps", "15",
            "--model", str(model), "--out", str(out)]
    assert s2l(args) == 0
    assert "was used to train" in capsys.readouterr().err
    summary = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert summary["seeds"] == [0, 1] and summary["world_in_model_training"] is True
    assert set(summary["configs"]) == {"lidar_clean", "s2l_smoke"}
    for metrics in summary["configs"].values():
        for key in ("ate_rmse_m", "final_ate_rmse_m", "max_error_in_smoke_m", "map_f1", "scans_total"):
            cell = metrics[key]
            assert len(cell["per_seed"]) == 2
            per_seed, summary_cells = ([np.nan if v is None else v for v in values]  # null: nothing to measure
                                       for values in (cell["per_seed"], [cell["mean"], cell["max"], cell["min"]]))
            np.testing.assert_equal(summary_cells, [np.mean(per_seed), np.max(per_seed), np.min(per_seed)])  # NaN equals NaN here
    assert (out / "figure.png").stat().st_size > 0

    runs = sorted(out.glob("*/seed*/run.json"))
    assert len(runs) == 4
    written = [r.stat().st_mtime_ns for r in runs]
    assert s2l(args) == 0  # the same inputs: every run is read back, none is redone
    assert [r.stat().st_mtime_ns for r in runs] == written
    assert json.loads((out / "metrics.json").read_text())["configs"] == summary["configs"]


def test_a_seed_or_configuration_twice_and_a_route_that_never_scans_are_errors(tmp_path, capsys):
    assert s2l(["experiment", "--configs", "lidar_clean", "lidar_clean", "--out", str(tmp_path)]) == 2
    assert "--configs: lidar_clean is given twice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        s2l(["experiment", "--seeds", "0,1,0", "--out", str(tmp_path)])
    assert "seed 0 is given twice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        s2l(["experiment", "--seeds", str(2**63), "--out", str(tmp_path)])  # ROS integer parameters are 64-bit
    assert "expected a seed from 0 to 2^63 - 1" in capsys.readouterr().err
    text = default_world_path().read_text()
    start = text.index("waypoints:")
    world = tmp_path / "stay.yaml"
    world.write_text(text[:start] + "waypoints:\n  - [3.6, 7.5]\n  - [3.5, 7.6]\n")  # within the waypoint radius
    assert s2l(["experiment", "--world", str(world), "--seeds", "0", "--configs", "lidar_clean",
                "--out", str(tmp_path / "exp")]) == 2
    assert "no ground truth to score: the run ended before its first scan" in capsys.readouterr().err
