"""A toy dataset in the `s2l dataset` format ("s2l-dataset-1"), for tests and smoke runs of the
training pipeline without the simulator.

Each toy world is a straight wall plus a box in front of it; a sample's true scan comes from a
random pose-like offset of both. Its energyscape is a Gaussian echo per beam at the true range,
weaker with range, blurred across azimuth (a wide beam, so neighbouring directions see each
other's echoes), on a noisy floor, in dB. Nothing here is the real sonar model.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.ndimage import convolve1d

from s2l_slam.conventions import (
    ENERGYSCAPE_RANGE_BINS,
    ENERGYSCAPE_RANGE_MAX,
    ENERGYSCAPE_RANGE_MIN,
    RANGE_CLASS_MAX,
    EnergyscapeAxes,
    azimuths,
)
from s2l_slam.net.data import DATASET_FORMAT

FLOOR_DB = -60.0


def toy_scans(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, A) true ranges: a wall at a random distance and angle, and a box-like blocker."""
    az = azimuths()
    wall_distance = rng.uniform(1.0, 6.0, (n, 1))
    wall_normal = rng.uniform(-0.6, 0.6, (n, 1))
    cos = np.cos(az - wall_normal)
    ranges = np.where(cos > 0.05, wall_distance / np.maximum(cos, 0.05), np.inf)
    box_centre = rng.uniform(-1.2, 1.2, (n, 1))
    box_width = rng.uniform(0.1, 0.5, (n, 1))
    box_range = rng.uniform(0.5, 3.0, (n, 1))
    in_box = np.abs(az - box_centre) < box_width
    ranges = np.where(in_box & (box_range < ranges), box_range, ranges)
    return np.where(ranges < RANGE_CLASS_MAX, ranges, np.inf).astype(np.float32)


def toy_energyscapes(rng: np.random.Generator, ranges: np.ndarray) -> np.ndarray:
    """(n, A, R) dB energyscapes for the given true ranges."""
    width = (ENERGYSCAPE_RANGE_MAX - ENERGYSCAPE_RANGE_MIN) / ENERGYSCAPE_RANGE_BINS
    centres = ENERGYSCAPE_RANGE_MIN + (np.arange(ENERGYSCAPE_RANGE_BINS) + 0.5) * width
    r = np.where(np.isfinite(ranges), ranges, 1e3)[..., None]
    echo = np.exp(-0.5 * ((centres - r) / 0.03) ** 2) / np.maximum(r, 0.3) ** 2
    beam = np.exp(-0.5 * (np.arange(-12, 13) / 5.0) ** 2)
    energy = convolve1d(echo, beam / beam.sum(), axis=1, mode="constant")
    noise = rng.exponential(10 ** (FLOOR_DB / 10), energy.shape)
    return (10 * np.log10(energy + noise)).astype(np.float16)


def write_toy_dataset(directory: str | Path, worlds: int, samples_per_world: int,
                      shard_size: int, seed: int = 0) -> Path:
    """Write DIR/manifest.json and shards; returns DIR."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    world_seeds = np.repeat(np.arange(worlds, dtype=np.int64) + 1000 * seed, samples_per_world)
    ranges = toy_scans(rng, len(world_seeds))
    energyscapes = toy_energyscapes(rng, ranges)
    shards = []
    for i, start in enumerate(range(0, len(world_seeds), shard_size)):
        part = slice(start, start + shard_size)
        name = f"shard-{i:05d}.npz"
        np.savez_compressed(
            directory / name, energyscape=energyscapes[part], ranges=ranges[part],
            pose=np.zeros((len(ranges[part]), 3)), world_seed=world_seeds[part],
        )
        shards.append({"file": name, "n": len(ranges[part]),
                       "world_seeds": sorted(set(world_seeds[part].tolist()))})
    manifest = {
        "format": DATASET_FORMAT,
        "seed": seed,
        "worlds": [{"seed": int(s), "hash": f"toy-{s}"} for s in sorted(set(world_seeds.tolist()))],
        "sonar": {"model": "toy"},
        "energyscape": dataclasses.asdict(EnergyscapeAxes(scale_floor=FLOOR_DB)),  # the shared layout, in dB
        "shards": shards,
    }
    (directory / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return directory
