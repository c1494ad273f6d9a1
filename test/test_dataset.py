"""`s2l dataset`: paired samples, shard format, determinism across workers, resume, drawing."""

import json

import numpy as np
import pytest

from s2l_slam import conventions
from s2l_slam.cli import main
from s2l_slam.sim.dataset import (
    DatasetSpec, generate_dataset, load_sample, make_samples, random_poses, shard_name, world_extra_noise_db, world_seed)
from s2l_slam.sim.generator import generate_world
from s2l_slam.sim.geometry import point_segment_distance
from s2l_slam.sim.sonar import Sonar

SPEC = DatasetSpec(worlds=2, samples_per_world=2, seed=9)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    return out, generate_dataset(SPEC, out, workers=2, progress=False)


def test_manifest_and_shards_follow_the_format(dataset):
    out, manifest = dataset
    assert manifest == json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "s2l-dataset-1" and manifest["seed"] == 9
    assert [w["seed"] for w in manifest["worlds"]] == [world_seed(9, 0), world_seed(9, 1)]
    assert all(len(w["hash"]) == 64 for w in manifest["worlds"])
    assert manifest["sonar"]["microphone_count"] == 32
    scape = manifest["energyscape"]
    assert (scape["azimuth_count"], scape["range_count"], scape["range_min"], scape["range_max"]) == (181, 500, 0.0, 5.0)
    assert scape["energy_scale"] == "dB" and scape["scale_floor"] < 0 and scape["scale_reference"] > 0
    assert [s["file"] for s in manifest["shards"]] == ["shard-00000.npz", "shard-00001.npz"]
    with np.load(out / "shard-00001.npz", allow_pickle=False) as shard:
        assert shard["energyscape"].dtype == np.float16 and shard["energyscape"].shape == (2, 181, 500)
        assert shard["ranges"].dtype == np.float32 and shard["ranges"].shape == (2, 181)
        assert shard["pose"].dtype == np.float64 and shard["pose"].shape == (2, 3)
        assert shard["world_seed"].dtype == np.int64 and list(shard["world_seed"]) == [world_seed(9, 1)] * 2


def test_same_seed_same_arrays_whatever_the_workers_and_resume_keeps_complete_shards(dataset, tmp_path):
    out, _ = dataset
    generate_dataset(SPEC, tmp_path, workers=1, progress=False)
    for name in (shard_name(0), shard_name(1)):
        with np.load(out / name) as a, np.load(tmp_path / name) as b:
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key])
    kept = (tmp_path / shard_name(0)).stat().st_mtime_ns
    (tmp_path / shard_name(1)).unlink()
    generate_dataset(SPEC, tmp_path, workers=1, progress=False)
    assert (tmp_path / shard_name(0)).stat().st_mtime_ns == kept
    with np.load(out / shard_name(1)) as a, np.load(tmp_path / shard_name(1)) as b:
        np.testing.assert_array_equal(a["energyscape"], b["energyscape"])
    # it may be extended by more worlds, not remade with other samples or cut to fewer worlds
    for other, why in ((DatasetSpec(worlds=2, samples_per_world=3, seed=9), "holds 2 samples per world, not 3"),
                       (DatasetSpec(worlds=1, samples_per_world=2, seed=9), "--worlds 1 would drop some")):
        with pytest.raises(ValueError, match=why):
            generate_dataset(other, tmp_path, workers=1, progress=False)
    assert (tmp_path / shard_name(0)).stat().st_mtime_ns == kept


def test_a_noise_spread_keeps_the_worlds_and_poses_and_raises_the_noise_of_half_of_them(dataset, tmp_path):
    out, _ = dataset
    spread = DatasetSpec(worlds=2, samples_per_world=2, seed=9, extra_noise_db=12.0)
    extra = [world_extra_noise_db(spread, i) for i in range(2)]
    assert extra == pytest.approx([1.46, 9.81], abs=0.01)  # seed 9's draws
    quiet = [world_extra_noise_db(DatasetSpec(1, 1, seed, extra_noise_db=12.0), 0) == 0.0 for seed in range(400)]
    assert 0.4 < np.mean(quiet) < 0.6
    manifest = generate_dataset(spread, tmp_path, workers=1, progress=False)
    assert manifest["extra_noise_db"] == 12.0 and manifest["worlds"] == json.loads((out / "manifest.json").read_text())["worlds"]
    for index in (0, 1):
        with np.load(out / shard_name(index)) as nominal, np.load(tmp_path / shard_name(index)) as noisy:
            np.testing.assert_array_equal(nominal["pose"], noisy["pose"])
            np.testing.assert_array_equal(nominal["ranges"], noisy["ranges"])
            np.testing.assert_allclose(noisy["extra_noise_db"], [extra[index]] * 2, rtol=1e-6)
            floor = [np.median(shard["energyscape"].astype(np.float64)) for shard in (nominal, noisy)]
            assert floor[1] - floor[0] == pytest.approx(extra[index], abs=1.0)  # the noise floor rises by it
    with pytest.raises(ValueError, match="noise spread"):
        generate_dataset(SPEC, tmp_path, workers=1, progress=False)


def test_poses_lie_in_free_space_and_ranges_are_the_ideal_lidar():
    world = generate_world(42)
    poses = random_poses(world, 50, np.random.default_rng(0), clearance=0.3)
    assert all(point_segment_distance(p[:2], world.segments).min() >= 0.25 for p in poses)
    xmin, ymin, xmax, ymax = world.bounds()
    assert np.all((poses[:, 0] > xmin) & (poses[:, 0] < xmax) & (poses[:, 1] > ymin) & (poses[:, 1] < ymax))
    scapes, ranges = make_samples(world, poses[:3], Sonar(), np.random.default_rng(1))
    assert scapes.shape == (3, 181, 500) and ranges.shape == (3, 181)
    finite = np.isfinite(ranges)
    assert np.all(ranges[finite] < conventions.RANGE_CLASS_MAX) and np.all(ranges[~finite] == np.inf)
    # from a known pose in a long box: the right wall at 3 m, nothing ahead within 5 m
    box = np.array([[8, -3, 8, 3], [8, 3, -2, 3], [-2, 3, -2, -3], [-2, -3, 8, -3]], dtype=float)
    world_box = type(world)("box", box, (0.0, 0.0, 0.0), np.zeros((2, 2)))
    _, r = make_samples(world_box, np.array([[0.5, 0.0, 0.0]]), Sonar())
    assert r[0, 0] == pytest.approx(3.0) and r[0, 90] == np.inf


def test_draw_writes_a_fig2_png(dataset, tmp_path):
    out, _ = dataset
    png = tmp_path / "fig2.png"
    assert main(["dataset", "--draw", str(out), "--index", "3", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert load_sample(out, 3)["world_seed"] == world_seed(9, 1)
    assert main(["dataset", "--draw", str(out), "--index", "4", "--out", str(png)]) == 2  # out of range
    with pytest.raises(ValueError, match="no sample -1: it holds 4, 0 to 3"):
        load_sample(out, -1)
