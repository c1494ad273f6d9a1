"""Training data: the shards written by `s2l dataset`, read lazily.

A dataset directory holds manifest.json (format "s2l-dataset-1": seeds, world seeds and hashes,
sonar and energyscape settings, the list of shards) and shard-NNNNN.npz files with
energyscape float16 (n, AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS) in dB, ranges float32
(n, AZIMUTH_COUNT) (+inf = no return within 5 m), pose float64 (n, 3), world_seed int64 (n,).

Shards are compressed, so they cannot be memory-mapped: `ShardDataset` decompresses a shard
when one of its samples is asked for and keeps the few most recent ones, and
`ShardWindowSampler` visits the shards a window at a time (shuffling samples within the window)
so that each shard is decompressed once per epoch.

Input normalisation: the model sees (dB - offset) / scale, with offset and scale the mean and
standard deviation of the training energyscapes' dB values (`energyscape_statistics`); they are
stored in the model config, so the model itself takes raw dB, as the sonar publishes it.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from s2l_slam.conventions import (
    AZIMUTH_COUNT,
    AZIMUTH_MAX,
    AZIMUTH_MIN,
    ENERGYSCAPE_RANGE_BINS,
    ENERGYSCAPE_RANGE_MAX,
    ENERGYSCAPE_RANGE_MIN,
    ENERGYSCAPE_SCALE_DB,
    range_to_class,
)

DATASET_FORMAT = "s2l-dataset-1"
SHARD_ARRAYS = ("energyscape", "ranges", "pose", "world_seed")


@dataclass(frozen=True)
class Manifest:
    path: Path
    seed: int
    worlds: list[dict]
    sonar: dict
    energyscape: dict
    shards: list[dict]
    extra_noise_db: float = 0.0
    """The spread of extra sonar noise its worlds were given (s2l dataset --extra-noise-db)."""

    @property
    def directory(self) -> Path:
        return self.path.parent


def read_manifest(data_dir: str | Path) -> Manifest:
    """Read and check DIR/manifest.json; any problem is a ValueError naming the file."""
    path = Path(data_dir) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no dataset manifest (make one with `s2l dataset`)")
    try:
        raw = json.loads(path.read_text())
        if raw.get("format") != DATASET_FORMAT:
            raise ValueError(f"format is {raw.get('format')!r}, expected {DATASET_FORMAT!r}")
        manifest = Manifest(
            path, int(raw["seed"]), list(raw["worlds"]), dict(raw["sonar"]),
            dict(raw["energyscape"]), list(raw["shards"]), float(raw.get("extra_noise_db", 0.0)),
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: not a valid {DATASET_FORMAT} manifest: {err}") from None
    expected = {
        "azimuth_min": AZIMUTH_MIN,  # the shared grid S2L-Net's scans are published on
        "azimuth_max": AZIMUTH_MAX,
        "azimuth_count": AZIMUTH_COUNT,
        "range_count": ENERGYSCAPE_RANGE_BINS,
        "range_min": ENERGYSCAPE_RANGE_MIN,
        "range_max": ENERGYSCAPE_RANGE_MAX,
        "energy_scale": ENERGYSCAPE_SCALE_DB,
    }
    wrong = {k: manifest.energyscape.get(k) for k, v in expected.items() if not _same(manifest.energyscape.get(k), v)}
    if wrong:
        raise ValueError(f"{path}: energyscape {wrong} does not match what S2L-Net takes {expected}")
    if not manifest.shards:
        raise ValueError(f"{path}: the dataset has no shards")
    return manifest


def _same(value, expected) -> bool:
    """A manifest's value is the expected one (floats as float32 messages carry them)."""
    if isinstance(expected, float):
        return isinstance(value, (int, float)) and math.isclose(value, expected, rel_tol=1e-6, abs_tol=1e-9)
    return value == expected


def load_shard(path: Path) -> dict[str, np.ndarray]:
    """All arrays of one shard, checked (never unpickles)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in SHARD_ARRAYS}
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{path}: not a readable dataset shard: {err}") from None
    n = len(arrays["world_seed"])
    shapes = {
        "energyscape": (n, AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS),
        "ranges": (n, AZIMUTH_COUNT),
        "pose": (n, 3),
    }
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ValueError(f"{path}: {name} has shape {arrays[name].shape}, expected {shape}")
    return arrays


def split_worlds(manifest: Manifest, validation_fraction: float, seed: int) -> tuple[set, set]:
    """(training, validation) seeds of the worlds in the shards: whole worlds are held out, so
    validation measures generalisation to unseen worlds. At least one world is held out when
    there are two, unless validation_fraction is 0."""
    present = {int(seed) for shard in manifest.shards for seed in shard["world_seeds"]}
    seeds = np.array(sorted(present), dtype=np.int64)
    n_val = 0 if validation_fraction == 0 else min(len(seeds) - 1, max(int(round(validation_fraction * len(seeds))), 1))
    held_out = np.random.default_rng(seed).permutation(seeds)[:max(n_val, 0)]
    return set(seeds.tolist()) - set(held_out.tolist()), set(held_out.tolist())


class ShardDataset(Dataset):
    """Samples (energyscape dB float16 (A, R), range classes int64 (A,), ranges float32 (A,))
    of the given worlds (all when None)."""

    def __init__(self, manifest: Manifest, worlds: set[int] | None = None, cache_shards: int = 4):
        self.manifest = manifest
        self.paths = [manifest.directory / s["file"] for s in manifest.shards]
        index = []
        for shard, path in enumerate(self.paths):
            if not path.is_file():
                raise FileNotFoundError(f"{path}: shard listed in {manifest.path} is missing")
            with np.load(path, allow_pickle=False) as npz:  # reads only this small array
                world = npz["world_seed"]
            rows = np.flatnonzero(np.isin(world, list(worlds))) if worlds is not None else (
                np.arange(len(world)))
            index.append(np.stack([np.full(len(rows), shard), rows], axis=1))
        self.index = np.concatenate(index).astype(np.int64)
        self.cache_shards = cache_shards
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return len(self.index)

    def shard(self, shard: int) -> dict[str, np.ndarray]:
        if shard not in self._cache:
            self._cache[shard] = load_shard(self.paths[shard])
            while len(self._cache) > self.cache_shards:
                self._cache.popitem(last=False)
        self._cache.move_to_end(shard)
        return self._cache[shard]

    def __getitem__(self, i: int):
        shard, row = self.index[i]
        arrays = self.shard(int(shard))
        ranges = arrays["ranges"][row]
        return (
            torch.from_numpy(np.ascontiguousarray(arrays["energyscape"][row])),
            torch.from_numpy(range_to_class(ranges)),
            torch.from_numpy(ranges.astype(np.float32)),
        )


class ShardWindowSampler(Sampler[int]):
    """Shard-local shuffling, split over distributed ranks.

    Each epoch the shards are shuffled (seed + epoch) and dealt round-robin to the ranks; a
    rank walks its shards `window` at a time, in random order within the window. Every rank
    yields the same number of samples (the smallest rank's count), as DDP needs."""

    def __init__(self, dataset: ShardDataset, window: int, seed: int, shuffle: bool = True,
                 rank: int = 0, world_size: int = 1):
        self.dataset, self.window, self.seed, self.shuffle = dataset, window, seed, shuffle
        self.rank, self.world_size, self.epoch = rank, world_size, 0
        shard_of = dataset.index[:, 0]
        self.by_shard = [np.flatnonzero(shard_of == s) for s in range(len(dataset.paths))]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _rank_shards(self, rng) -> list[list[int]]:
        order = rng.permutation(len(self.by_shard)) if self.shuffle else range(len(self.by_shard))
        order = [s for s in order if len(self.by_shard[s])]
        return [order[r::self.world_size] for r in range(self.world_size)]

    def __len__(self) -> int:
        rng = np.random.default_rng(self.seed + self.epoch)
        return min(sum(len(self.by_shard[s]) for s in shards) for shards in self._rank_shards(rng))

    def __iter__(self):
        rng = np.random.default_rng(self.seed + self.epoch)
        shards = self._rank_shards(rng)
        count = min(sum(len(self.by_shard[s]) for s in mine) for mine in shards)
        mine = shards[self.rank]
        out = []
        for start in range(0, len(mine), self.window):
            samples = np.concatenate([self.by_shard[s] for s in mine[start:start + self.window]])
            out.append(rng.permutation(samples) if self.shuffle else samples)
        return iter(np.concatenate(out)[:count].tolist() if out else [])


def energyscape_statistics(dataset: ShardDataset, max_samples: int = 512,
                           seed: int = 0) -> tuple[float, float]:
    """(mean, standard deviation) of the dB values of up to max_samples samples, drawn from the
    first shards in a fixed order (cheap: few shards are decompressed)."""
    picks = ShardWindowSampler(dataset, window=1, seed=seed, shuffle=False)
    values = np.stack([dataset[i][0].numpy() for i in list(picks)[:max_samples]])
    values = values.astype(np.float64)
    std = float(values.std())
    return float(values.mean()), std if std > 0 and math.isfinite(std) else 1.0
