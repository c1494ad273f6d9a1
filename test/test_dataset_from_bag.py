"""s2l dataset --from-bag: paired samples from a recording, as a user with a real sonar makes them."""

import json
from pathlib import Path

import numpy as np

from s2l_slam.cli import main as s2l
from s2l_slam.net.data import read_manifest, split_worlds
from s2l_slam.pipeline import run
from s2l_slam.net.weights import seen_world_hashes
from s2l_slam.sim.dataset import load_sample
from s2l_slam.sim.world import default_world_path, load_world, world_hash


def test_dataset_from_a_recorded_bag_pairs_energyscapes_with_reprojected_scans(tmp_path, capsys):
    run("odom_smoke", seed=1, out_dir=tmp_path / "live", record=True, max_steps=12, progress=False)
    assert s2l(["dataset", "--from-bag", str(tmp_path / "live" / "bag"), "--out", str(tmp_path / "ds")]) == 0
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["shards"][0]["n"] + sum(manifest["skipped"].values()) == 12
    sample = load_sample(tmp_path / "ds", 0)
    assert sample["energyscape"].shape == (181, 500) and sample["ranges"].shape == (181,)
    ranges = sample["ranges"]
    assert np.all(np.isinf(ranges) | (ranges < 5.0)) and np.isfinite(ranges).sum() > 50
    # a model trained on it counts the simulated world the bag was recorded in as trained on
    office = world_hash(load_world(default_world_path()))
    assert manifest["worlds"][0]["simulated_world"] == office
    assert office in seen_world_hashes({"training_worlds": manifest["worlds"]})
    # the shipped model scored on it, as on a held-out recording of one's own
    report = tmp_path / "eval.json"
    assert s2l(["eval-net", "--data", str(tmp_path / "ds"), "--samples", "5", "--json", str(report)]) == 0
    scored = json.loads(report.read_text())
    assert scored["samples"] == 5 and scored["dataset"] == str(tmp_path / "ds") and 0.0 <= scored["within_10cm"] <= 1.0
    # two recordings: two worlds, one of which training holds out
    run("odom_smoke", seed=2, out_dir=tmp_path / "live2", record=True, max_steps=12, progress=False)
    bags = [str(tmp_path / "live" / "bag"), str(tmp_path / "live2" / "bag")]
    assert s2l(["dataset", "--from-bag", *bags, "--out", str(tmp_path / "both")]) == 0
    both = read_manifest(tmp_path / "both")
    assert [w["source"] for w in both.worlds] == [str(Path(b).resolve()) for b in bags]
    assert both.worlds[0]["hash"] == manifest["worlds"][0]["hash"] and len({w["seed"] for w in both.worlds}) == 2
    assert [s["world_seeds"] for s in both.shards] == [[w["seed"]] for w in both.worlds]
    assert s2l(["eval-net", "--data", str(tmp_path / "both"), "--samples", "4", "--json", str(report)]) == 0
    assert len(json.loads(report.read_text())["worlds"]) == 2  # a few samples still span every recording
    training, validation = split_worlds(both, 0.1, seed=0)
    assert len(training) == len(validation) == 1
    # a dataset is never written over
    assert s2l(["dataset", "--from-bag", str(tmp_path / "live" / "bag"), "--out", str(tmp_path / "ds")]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert json.loads((tmp_path / "ds" / "manifest.json").read_text()) == manifest
    # another robot's topics and frames, named
    assert s2l(["dataset", "--from-bag", str(tmp_path / "live" / "bag"), "--out", str(tmp_path / "other"),
                "--lidar-topic", "/scan_front"]) == 2
    assert "has no /scan_front (--lidar-topic); its LaserScan topics with messages: /lidar/scan" in capsys.readouterr().err
    assert s2l(["dataset", "--from-bag", str(tmp_path / "live" / "bag"), "--out", str(tmp_path / "seeded"),
                "--seed", "4"]) == 2
    assert "--seed: for generated worlds" in capsys.readouterr().err
