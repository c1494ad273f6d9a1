"""Paired training data for S2L-Net: sonar energyscapes and the ideal LiDAR scan from the same
origin, at random valid poses in procedurally generated worlds.

Layout of a dataset directory (format "s2l-dataset-1"):
- manifest.json: {"format", "seed", "worlds": [{"seed", "hash"}], "sonar": {SonarConfig fields}, "extra_noise_db",
  "energyscape": {"azimuth_count", "range_count", "range_min", "range_max", "energy_scale",
  "scale_reference", "scale_floor"}, "shards": [{"file", "n", "world_seeds"}]}
- shard-00000.npz ... (np.savez_compressed, no object arrays), one per world:
  energyscape float16 (n, 181, 500) dB; ranges float32 (n, 181) m, +inf where the LiDAR sees
  nothing within 5 m; pose float64 (n, 3) the sonar's pose (x, y, theta) in the world;
  world_seed int64 (n,); extra_noise_db float32 (n,) how much noisier than "sonar" the world's
  sonar was (0 unless the spec spreads the noise).
Everything follows from the dataset seed: world i has seed world_seed(seed, i) and its poses and
noise come from a generator seeded with (seed, i), so the arrays do not depend on the number of
workers or on resuming.
"""

from __future__ import annotations

import dataclasses

import json
import multiprocessing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from s2l_slam import conventions
from s2l_slam.config import as_dict
from s2l_slam.sim.geometry import ray_cast
from s2l_slam.sim.sonar import Sonar, SonarConfig

FORMAT = "s2l-dataset-1"
MANIFEST = "manifest.json"
_GRID = 0.05  # m, free-space raster used to draw poses


@dataclass(frozen=True)
class DatasetSpec:
    """What `s2l dataset` generates."""

    worlds: int
    samples_per_world: int
    seed: int
    clearance: float = 0.3  # m, poses keep at least this distance from every wall
    sonar: SonarConfig = SonarConfig()
    extra_noise_db: float = 0.0
    """Spread of the sonar's noise over the worlds: half of them keep `sonar`'s, the other half
    get a uniform random 0 to this many dB more (a real sonar is rarely as quiet as the
    simulated one); 0: every world has `sonar`'s noise."""


def world_extra_noise_db(spec: DatasetSpec, index: int) -> float:
    """How many dB noisier than spec.sonar the index-th world's sonar is. Its own generator, so
    the worlds and poses are those of the same spec without the spread."""
    if spec.extra_noise_db <= 0:
        return 0.0
    return spec.extra_noise_db * max(0.0, float(np.random.default_rng([spec.seed, index, 1]).uniform(-1.0, 1.0)))


def world_seed(seed: int, index: int) -> int:
    """Seed of the index-th generated world of a dataset."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def free_space(world, clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (C, 2) of the free space reachable from the world's start, at least
    `clearance` from every wall, and the raster cell size as a (2,) array."""
    xmin, ymin, xmax, ymax = world.bounds()
    origin = np.array([xmin, ymin]) - _GRID
    shape = (int(np.ceil((ymax - ymin) / _GRID)) + 3, int(np.ceil((xmax - xmin) / _GRID)) + 3)
    seg = world.segments
    steps = np.maximum(2, np.ceil(np.hypot(*(seg[:, 2:] - seg[:, :2]).T) / (_GRID / 4)).astype(int))
    t = np.concatenate([np.linspace(0.0, 1.0, n) for n in steps])
    owner = np.repeat(np.arange(len(seg)), steps)
    points = seg[owner, :2] + t[:, None] * (seg[owner, 2:] - seg[owner, :2])
    cells = np.floor((points - origin) / _GRID).astype(int)
    wall = np.zeros(shape, dtype=bool)
    wall[cells[:, 1], cells[:, 0]] = True
    clear = ndimage.distance_transform_edt(~wall) * _GRID > clearance
    labels, _ = ndimage.label(clear)
    sx, sy = np.floor((np.asarray(world.start[:2]) - origin) / _GRID).astype(int)
    if labels[sy, sx] == 0:
        raise ValueError(f"{world.name}: the start pose is not in free space")
    rows, cols = np.nonzero(labels == labels[sy, sx])
    return origin + (np.column_stack([cols, rows]) + 0.5) * _GRID, np.full(2, _GRID)


def random_poses(world, count: int, rng: np.random.Generator, clearance: float = 0.3) -> np.ndarray:
    """`count` sonar poses (x, y, theta) uniformly over the reachable free space, any heading."""
    centres, cell = free_space(world, clearance)
    pick = rng.integers(0, len(centres), count)
    xy = centres[pick] + rng.uniform(-0.5, 0.5, (count, 2)) * cell
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, count)])


def lidar_ranges(world, poses: np.ndarray) -> np.ndarray:
    """Ideal LiDAR ranges (n, 181) float32 from each pose on the shared grid; +inf where nothing
    is hit within the network's 5 m."""
    az = conventions.azimuths()
    out = np.empty((len(poses), len(az)), dtype=np.float32)
    for i, (x, y, theta) in enumerate(poses):
        out[i], _ = ray_cast(world.segments, (x, y), theta + az, conventions.RANGE_CLASS_MAX)
    return out


def make_samples(world, poses: np.ndarray, sonar: Sonar, rng: np.random.Generator | None = None):
    """Paired samples at `poses` (n, 3): energyscapes (n, 181, 500) float32 dB and LiDAR ranges
    (n, 181) float32."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    scapes = np.stack([sonar.energyscape(world, pose, rng) for pose in poses]) if len(poses) else (
        np.zeros((0, conventions.AZIMUTH_COUNT, conventions.ENERGYSCAPE_RANGE_BINS), np.float32))
    return scapes, lidar_ranges(world, poses)


def energyscape_metadata(sonar: Sonar) -> dict:
    return dataclasses.asdict(sonar.metadata.axes)


def _world_task(args) -> tuple[int, int, str]:
    """Generate and write the shard of world `index`; returns (index, world seed, world hash)."""
    from s2l_slam.sim.generator import generate_world
    from s2l_slam.sim.world import world_hash

    spec, index, out = args
    seed = world_seed(spec.seed, index)
    world = generate_world(seed)
    rng = np.random.default_rng([spec.seed, index])
    poses = random_poses(world, spec.samples_per_world, rng, spec.clearance)
    extra_db = world_extra_noise_db(spec, index)
    sonar = dataclasses.replace(spec.sonar, noise_rms=spec.sonar.noise_rms * 10.0 ** (extra_db / 20.0))
    scapes, ranges = make_samples(world, poses, Sonar(sonar), rng)
    path = Path(out) / shard_name(index)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, energyscape=scapes.astype(np.float16), ranges=ranges, pose=poses,
                        world_seed=np.full(len(poses), seed, dtype=np.int64),
                        extra_noise_db=np.full(len(poses), extra_db, dtype=np.float32))
    tmp.replace(path)
    return index, seed, world_hash(world)


def _complete_shard(path: Path, n: int) -> bool:
    try:
        with np.load(path, allow_pickle=False) as data:
            return all(len(data[k]) == n for k in ("energyscape", "ranges", "pose", "world_seed"))
    except (OSError, ValueError, KeyError, EOFError):
        return False


def generate_dataset(spec: DatasetSpec, out: str | Path, workers: int = 2, progress: bool = True) -> dict:
    """Write (or complete, or extend by more worlds) a dataset directory; returns the manifest.
    Complete shards already there are kept, so an interrupted run resumes where it stopped."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / MANIFEST
    done: dict[int, tuple[int, str]] = {}
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if (old.get("seed"), old.get("sonar"), old.get("extra_noise_db", 0.0)) != (
                spec.seed, as_dict(spec.sonar), spec.extra_noise_db):
            raise ValueError(f"{manifest_path}: holds a dataset with another seed, sonar or noise spread; use another --out")
        # completing or extending it is fine; remaking its shards or dropping worlds is not
        if old.get("samples_per_world", spec.samples_per_world) != spec.samples_per_world:
            raise ValueError(f"{manifest_path}: holds {old['samples_per_world']} samples per world, not "
                             f"{spec.samples_per_world}; give the same --samples-per-world, or use another --out")
        if len(old.get("worlds", [])) > spec.worlds:
            raise ValueError(f"{manifest_path}: holds {len(old['worlds'])} worlds; --worlds {spec.worlds} would drop "
                             "some; give at least as many, or use another --out")
        done = {i: (w["seed"], w["hash"]) for i, w in enumerate(old.get("worlds", []))
                if i < spec.worlds and w is not None and _complete_shard(out / shard_name(i), spec.samples_per_world)}
    todo = [i for i in range(spec.worlds) if i not in done]
    bar = tqdm(total=spec.worlds, initial=len(done), unit="world", desc="dataset", disable=not progress)

    def record(result):
        index, seed, digest = result
        done[index] = (seed, digest)
        _write_manifest(manifest_path, spec, done)
        bar.update(1)

    _write_manifest(manifest_path, spec, done)
    tasks = [(spec, i, str(out)) for i in todo]
    if workers > 1 and len(tasks) > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for result in pool.imap_unordered(_world_task, tasks):
                record(result)
    else:
        for task in tasks:
            record(_world_task(task))
    bar.close()
    return _write_manifest(manifest_path, spec, done)


def _write_manifest(path: Path, spec: DatasetSpec, done: dict[int, tuple[int, str]]) -> dict:
    indices = sorted(done)
    manifest = {
        "format": FORMAT,
        "seed": spec.seed,
        "samples_per_world": spec.samples_per_world,
        "worlds": [{"seed": done[i][0], "hash": done[i][1]} if i in done else None for i in range(spec.worlds)],
        "sonar": as_dict(spec.sonar),
        "extra_noise_db": spec.extra_noise_db,
        "energyscape": energyscape_metadata(Sonar(spec.sonar)),
        "shards": [{"file": shard_name(i), "n": spec.samples_per_world, "world_seeds": [done[i][0]]} for i in indices],
    }
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    tmp.replace(path)
    return manifest


def load_sample(directory: str | Path, index: int) -> dict:
    """Sample `index` (counted over the shards in manifest order) as a dict of arrays."""
    directory = Path(directory)
    manifest_path = directory / MANIFEST
    if not manifest_path.exists():
        raise FileNotFoundError(f"{manifest_path}: no dataset manifest")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{manifest_path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    total = sum(shard["n"] for shard in manifest["shards"])
    if not 0 <= index < total:
        raise ValueError(f"{directory}: no sample {index}: it holds {total}, 0 to {total - 1}")
    for shard in manifest["shards"]:
        if index < shard["n"]:
            with np.load(directory / shard["file"], allow_pickle=False) as data:
                return {k: data[k][index] for k in data.files}
        index -= shard["n"]
