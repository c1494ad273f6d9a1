"""Paired S2L-Net samples from a recorded bag: the route for users with a real sonar and LiDAR.

Every energyscape is paired with the LiDAR scan of the nearest stamp (within max_dt). The scan
is reprojected from the LiDAR's mounting into the sonar's (both from the chains of /tf_static
from base_link to the frames the messages name: s2l_slam.frames) on the shared azimuth grid,
which the energyscapes must be on too, and clipped to the network's 5 m. Energyscapes that
arrived while the last /smoke_detected said true are skipped: a smoke-blinded LiDAR is no
teacher. The samples are written in `s2l dataset`'s format into a folder of their own, each
bag counting as one "world" (its hash is the hash of its files, its seed taken from the hash),
so training holds whole bags out for validation; one bag alone has none to hold out, and
training on it picks its best epoch by the training loss and fits no return threshold. A bag
that `s2l demo` recorded in a simulated world (its run.json) also records
that world's hash, so that `s2l eval-net` and `s2l experiment` know the world was trained on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool
from tf2_msgs.msg import TFMessage
from tqdm import tqdm

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions
from s2l_slam.conventions import EnergyscapeAxes
from s2l_slam.bag.io import check_topics, mcap_files, read_bag
from s2l_slam.frames import StaticTransforms
from s2l_slam.nodes.messages import add_static_transforms, energyscape_arrays, scan_from_message, stamp_to_ns
from s2l_slam.selection.reprojection import AngleGrid, reproject
from s2l_slam.sim.dataset import FORMAT, MANIFEST, shard_name

log = logging.getLogger(__name__)

SONAR_GRID = AngleGrid(conventions.AZIMUTH_MIN, conventions.AZIMUTH_INCREMENT, conventions.AZIMUTH_COUNT)


def bag_hash(path: str | Path) -> str:
    digest = hashlib.sha256()
    for file in mcap_files(path):
        with file.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def bag_world_seed(digest: str) -> int:
    """A bag's "world" seed, from its hash: the same bag is the same world in every dataset."""
    return int(digest[:15], 16)


def dataset_from_bags(
    bags: list,
    out: str | Path,
    *,
    lidar_topic: str = "/" + conventions.TOPIC_LIDAR_SCAN,
    energyscape_topic: str = "/" + conventions.TOPIC_ENERGYSCAPE,
    smoke_topic: str = "/" + conventions.TOPIC_SMOKE,
    base_frame: str = conventions.FRAME_BASE,
    max_dt: float = 0.05,
    shard_size: int = 500,
) -> dict:
    """Write the bags' paired samples to `out` (a new folder, or an empty one), each bag one
    world (so training holds whole bags out for validation); returns the manifest. The
    sensors' frames are those their messages name; every bag's energyscapes must be alike."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        leftover = "" if (out / MANIFEST).exists() else " (shards without a manifest: a run that stopped; remove it)"
        raise FileExistsError(f"{out} is not empty{leftover}: a dataset goes into a folder of its own")
    out.mkdir(parents=True, exist_ok=True)
    shards, worlds, axes, skipped = [], [], None, {"no_scan_near": 0, "smoke": 0, "malformed": 0}
    for bag in bags:
        digest = bag_hash(bag)
        seed, energyscapes, targets, first_shard = bag_world_seed(digest), [], [], len(shards)
        for image, target, these in _paired_samples(bag, lidar_topic, energyscape_topic, smoke_topic, base_frame,
                                                    max_dt, skipped):
            if axes is None:
                axes = these
            elif (mismatch := axes.mismatch(these)) is not None:
                raise ValueError(f"{bag}: its energyscapes are not those of {bags[0]}: {mismatch}")
            energyscapes.append(image)
            targets.append(target)
            if len(energyscapes) == shard_size:
                shards.append(_write_shard(out, len(shards), energyscapes, targets, seed))
                energyscapes, targets = [], []
        if energyscapes:
            shards.append(_write_shard(out, len(shards), energyscapes, targets, seed))
        if len(shards) == first_shard:
            raise ValueError(f"{bag}: no energyscape on {energyscape_topic} could be paired ({skipped})")
        worlds.append({"seed": seed, "hash": digest, "source": str(Path(bag).resolve()),
                       **({"simulated_world": simulated} if (simulated := _simulated_world_hash(bag)) else {})})
    manifest = {
        "format": FORMAT,
        "seed": -1,
        "worlds": worlds,
        "sonar": {},
        "energyscape": dataclasses.asdict(axes),
        "shards": shards,
        "skipped": skipped,
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def _simulated_world_hash(bag) -> str | None:
    """The geometry hash (world_hash) of the simulated world a bag was recorded in, from the
    run.json beside it, where its world file is still the one recorded."""
    from s2l_slam.sim.world import load_world, world_hash

    info_file = Path(bag).parent / "run.json"
    info = json.loads(info_file.read_text()) if info_file.is_file() else {}
    world = info.get("world")
    if not world:
        return None
    recorded = info.get("inputs", {}).get("world_sha256")
    if not Path(world).is_file() or (recorded and hashlib.sha256(Path(world).read_bytes()).hexdigest() != recorded):
        log.warning("%s was recorded in the simulated world %s, which is no longer there as it was: s2l eval-net "
                    "cannot tell that world was trained on", bag, world)
        return None
    return world_hash(load_world(world))


def _paired_samples(bag, lidar_topic, energyscape_topic, smoke_topic, base_frame, max_dt, skipped: dict):
    """(energyscape float16, target ranges float32, its axes) of each of the bag's energyscapes
    that pairs with a clean scan; `skipped` counts the rest."""
    topics = check_topics(bag, [(lidar_topic, "sensor_msgs/msg/LaserScan", "--lidar-topic", True),
                                (energyscape_topic, "s2l_interfaces/msg/Energyscape", "--energyscape-topic", True),
                                (smoke_topic, "std_msgs/msg/Bool", "--smoke-topic", False)])
    scans, mounts, smoke = _scans_mounts_and_smoke(bag, lidar_topic, smoke_topic)
    if not scans:
        raise ValueError(f"{bag}: no LaserScan on {lidar_topic}")
    if smoke is None:
        log.warning("%s: no message on %s: every scan is taken as clean (a smoke-blinded one would teach the network "
                    "its blindness)", bag, smoke_topic)
    frame = next(iter(scans.values()))[2]
    lidar_mount = mounts.mounting(base_frame, frame)
    if lidar_mount is None:
        raise ValueError(f"{bag}: /tf_static has no chain {base_frame} -> {frame} to pair the sensors with")
    stamps = np.array(sorted(scans))
    axes, sonar_mount = None, None
    progress = tqdm(total=topics[energyscape_topic].count, desc=f"{Path(bag).name}: energyscapes", leave=False)
    for msg in read_bag(bag):
        if msg.topic != energyscape_topic:
            continue
        progress.update()
        energyscape = deserialize_message(msg.data, Energyscape)
        try:
            image, these = energyscape_arrays(energyscape)
        except ValueError:
            skipped["malformed"] += 1
            continue
        if axes is None:
            axes, sonar_frame = these, energyscape.header.frame_id or conventions.FRAME_SONAR
            _check_shared_grid(bag, axes)
            sonar_mount = mounts.mounting(base_frame, sonar_frame)
            if sonar_mount is None:
                raise ValueError(f"{bag}: /tf_static has no chain {base_frame} -> {sonar_frame} to pair the sensors with")
        elif axes.mismatch(these) is not None:  # one sonar, one layout and scale: another is no sample of it
            skipped["malformed"] += 1
            continue
        t = stamp_to_ns(energyscape.header.stamp)
        i = np.searchsorted(stamps, t)
        candidates = stamps[max(i - 1, 0) : i + 1]  # the scans just before and after
        nearest = candidates[np.argmin(np.abs(candidates - t))]
        if abs(nearest - t) > max_dt * 1e9:
            skipped["no_scan_near"] += 1
            continue
        # the flag has no stamp of its own: judged at the energyscape's arrival in the bag
        if smoke is not None and _smoke_at(smoke, msg.timestamp_ns):
            skipped["smoke"] += 1
            continue
        ranges, grid, _ = scans[nearest]
        target, _ = reproject(ranges, grid, lidar_mount, sonar_mount, SONAR_GRID, fill_gaps=True)
        # what stays NaN (LiDAR readings marked invalid, directions it did not cover) is
        # labelled no return: a known limitation of bag-made targets (docs/MODEL_CARD.md)
        target[np.isnan(target) | (target >= conventions.RANGE_CLASS_MAX)] = np.inf
        yield image.astype(np.float16), target.astype(np.float32), axes
    progress.close()


def _check_shared_grid(bag, axes: EnergyscapeAxes) -> None:
    """S2L-Net predicts, and the selector reads, scans on the shared azimuth grid: a sonar
    imaged over another span would be paired with targets on the wrong bearings."""
    shared = dataclasses.replace(axes, azimuth_min=conventions.AZIMUTH_MIN, azimuth_max=conventions.AZIMUTH_MAX,
                                 azimuth_count=conventions.AZIMUTH_COUNT)
    mismatch = shared.mismatch(axes)
    if mismatch is not None:
        raise ValueError(f"{bag}: its energyscapes are not on the shared azimuth grid ({conventions.AZIMUTH_COUNT} "
                         f"azimuths, -90 to +90 deg) S2L-Net predicts on: {mismatch}")


def _scans_mounts_and_smoke(bag, lidar_topic, smoke_topic):
    """The bag's scans by stamp, its static tree, and its smoke flags by arrival (None where it
    holds none)."""
    scans: dict[int, tuple] = {}
    mounts = StaticTransforms()
    smoke: list[tuple[int, bool]] = []
    for msg in read_bag(bag):
        if msg.topic == lidar_topic:
            scan = scan_from_message(deserialize_message(msg.data, LaserScan))  # refuses a malformed scan
            scans[scan.stamp_ns] = (scan.ranges, scan.grid, scan.frame_id)
        elif msg.topic == conventions.TOPIC_TF_STATIC:
            for refused in add_static_transforms(mounts, deserialize_message(msg.data, TFMessage)):
                log.warning("%s: ignored a static transform: %s", bag, refused)
        elif msg.topic == smoke_topic:
            smoke.append((msg.timestamp_ns, deserialize_message(msg.data, Bool).data))
    if not smoke:  # no detector recorded (or one that never spoke)
        return scans, mounts, None
    order = sorted(smoke)
    return scans, mounts, (np.array([s for s, _ in order], dtype=np.int64), np.array([f for _, f in order], dtype=bool))


def _smoke_at(smoke: tuple[np.ndarray, np.ndarray], t: int) -> bool:
    """The last smoke flag received up to t (False if none)."""
    stamps, flags = smoke
    i = np.searchsorted(stamps, t, side="right") - 1
    return bool(i >= 0 and flags[i])


def _write_shard(out: Path, index: int, energyscapes: list, targets: list, world_seed: int) -> dict:
    n = len(energyscapes)
    np.savez_compressed(
        out / shard_name(index),
        energyscape=np.stack(energyscapes),
        ranges=np.stack(targets),
        pose=np.full((n, 3), np.nan),  # the sonar's true pose is unknown in a recording
        world_seed=np.full(n, world_seed, dtype=np.int64),
    )
    return {"file": shard_name(index), "n": n, "world_seeds": [world_seed]}
