"""One run of the whole graph in the lock-step harness: simulator, (predictor, selector,) SLAM,
optionally the recorder; then its outputs (map, trajectory) and metrics against ground truth.

The nodes never see ground truth: /ground_truth/odom is collected here, by the evaluation.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from nav_msgs.msg import Odometry
from s2l_interfaces.msg import SelectorState
from tf2_msgs.msg import TFMessage

from s2l_slam import conventions
from s2l_slam.bag.io import check_topics, mcap_files
from s2l_slam.configurations import CONFIGURATIONS
from s2l_slam.evaluation.metrics import (
    anchor,
    map_metrics,
    occupied_points,
    trajectory_metrics,
    visible_wall_points,
)
from s2l_slam.harness import Harness
from s2l_slam.jsonio import numbers_from_json, to_json
from s2l_slam.net.predict import resolved_precision
from s2l_slam.net.weights import SHIPPED_WEIGHTS
from s2l_slam.nodes.base import LatencyMeter
from s2l_slam.nodes.messages import odometry_to_pose, stamp_to_seconds, transform_to_pose
from s2l_slam.nodes.player_node import PlayerNode
from s2l_slam.nodes.predictor_node import PredictorConfig, PredictorNode
from s2l_slam.nodes.recorder_node import RecorderConfig, RecorderNode
from s2l_slam.nodes.selector_node import SelectorNode
from s2l_slam.nodes.sim_node import SimNode
from s2l_slam.nodes.slam_node import SlamNode
from s2l_slam.sim.scenario import SimConfig, drive_route
from s2l_slam.sim.world import default_world_path, load_world, world_hash
from s2l_slam.slam.grid import OccupancyGrid
from s2l_slam.slam.io import write_map_png, write_map_server, write_tum
from s2l_slam.slam.pose import compose

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    configuration: str
    seed: int
    smoke: bool
    scans: int
    wall_s: float
    metrics: dict
    final_stamps: np.ndarray
    final_poses: np.ndarray
    online_poses: np.ndarray
    truth_anchored: np.ndarray
    grid: OccupancyGrid
    bag_problems: list[str] = dataclasses.field(default_factory=list)
    """A replay's: damage in the bag that ended it early (a truncated file, say)."""

    def save(self, out: Path) -> None:
        """Everything a summary or a figure needs later (run.npz + metrics.json)."""
        np.savez_compressed(
            out / RUN_FILE,
            final_stamps=self.final_stamps, final_poses=self.final_poses, online_poses=self.online_poses,
            truth_anchored=self.truth_anchored, log_odds=self.grid.log_odds, observed=self.grid.observed,
            origin=self.grid.origin, resolution=self.grid.resolution,
        )
        info = {"configuration": self.configuration, "seed": self.seed, "smoke": self.smoke, "scans": self.scans,
                "wall_s": self.wall_s}
        (out / "metrics.json").write_text(to_json({**info, **self.metrics}, indent=2) + "\n")

    @classmethod
    def load(cls, out: Path) -> RunResult:
        info = numbers_from_json(json.loads((out / "metrics.json").read_text()))
        with np.load(out / RUN_FILE, allow_pickle=False) as a:
            grid = OccupancyGrid(a["log_odds"], a["observed"], a["origin"], float(a["resolution"]))
            arrays = {k: a[k] for k in ("final_stamps", "final_poses", "online_poses", "truth_anchored")}
        head = {k: info.pop(k) for k in ("configuration", "seed", "smoke", "scans", "wall_s")}
        return cls(**head, metrics=info, grid=grid, **arrays)


RUN_FILE = "run.npz"


# What a replay publishes from a recorded bag: the sensors, odometry and static TF (and ground
# truth, for the evaluation only) -- never the old /clock, /scan, /map, /path or map->odom.
REPLAYED_TOPICS = (
    conventions.TOPIC_LIDAR_SCAN,
    conventions.TOPIC_ENERGYSCAPE,
    conventions.TOPIC_SMOKE,
    conventions.TOPIC_ODOM,
    conventions.TOPIC_TF,
    conventions.TOPIC_TF_STATIC,
    conventions.TOPIC_GROUND_TRUTH,
)


def run(
    configuration: str,
    *,
    world_path: str | Path | None = None,
    seed: int = 0,
    out_dir: str | Path | None = None,
    record: bool = False,
    max_steps: int | None = None,
    progress: bool = True,
    model: str | Path | None = None,
) -> RunResult:
    """Simulate `configuration` on a world and evaluate it (model: S2L-Net weights, default
    the shipped ones)."""
    cfg = CONFIGURATIONS[configuration]
    world_path = str(world_path or default_world_path())

    def source(h: Harness) -> SimNode:
        return h.add(
            SimNode, seed=seed, simulate_smoke=cfg.smoke, simulate_sonar=cfg.predictor or record,
            **{"world.path": world_path},
        )

    total = _route_scans(_sha256(world_path), world_path) if progress else None
    result = _execute(cfg, world_path, seed, source, out_dir, record, max_steps, progress, model,
                      min(total, max_steps or total) if total else None)
    if out_dir is not None:
        info = {"configuration": configuration, "seed": seed, "world": str(Path(world_path).resolve()),
                # the weights a replay takes by default (null: the shipped ones)
                **({"model": str(Path(model).resolve()) if model else None} if cfg.predictor else {}),
                "inputs": run_inputs(configuration, world_path, seed, model, max_steps)}
        (Path(out_dir) / "run.json").write_text(json.dumps(info, indent=2) + "\n")
    return result


@functools.cache
def _route_scans(world_sha256: str, world_path: str) -> int:
    """A progress bar's total: the scans of a run of the route (the robot's true path does not
    depend on the seed), once per world file's content."""
    return drive_route(load_world(world_path), SimConfig()).scans


def _sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# the libraries whose arithmetic a run's numbers depend on
NUMERIC_LIBRARIES = ("numpy", "scipy", "gtsam", "torch")


@functools.cache
def code_sha256() -> str:
    """Of this package's Python source (paths and contents): a run made by other code is redone."""
    root = Path(__file__).parent
    digest = hashlib.sha256()
    for source in sorted(root.rglob("*.py")):
        digest.update(source.relative_to(root).as_posix().encode() + b"\0" + source.read_bytes())
    return digest.hexdigest()


def run_inputs(configuration: str, world_path: str | Path, seed: int,
               model: str | Path | None = None, max_steps: int | None = None) -> dict:
    """What a run's result depends on: the code and the numeric libraries' versions, the world
    file's and (for the configurations with S2L-Net) the weights' content and the inference
    precision, the seed and the length. A finished run records it in run.json, and `s2l
    experiment` reuses a run only when it is the same."""
    uses_model = CONFIGURATIONS[configuration].predictor
    return {
        "configuration": configuration,
        "seed": seed,
        "world_sha256": _sha256(world_path),
        "model_sha256": _sha256(model or SHIPPED_WEIGHTS) if uses_model else None,
        "max_steps": max_steps,
        # the predictor node's default precision as this CPU resolves it (bfloat16 or float32)
        **({"precision": resolved_precision(PredictorConfig().precision)} if uses_model else {}),
        "code_sha256": code_sha256(),
        "libraries": {name: importlib.metadata.version(name) for name in NUMERIC_LIBRARIES},
    }


def replay(
    bag: str | Path,
    *,
    configuration: str | None = None,
    world_path: str | Path | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    model: str | Path | None = None,
) -> RunResult:
    """Replay a recorded run's sensor data into fresh processing nodes and evaluate it. The
    configuration, seed, world and S2L-Net weights default to the run.json written beside the
    bag; other weights are the recording's sensor data through another network (a warning says
    that its results are not the live run's)."""
    bag = Path(bag)
    mcap_files(bag)  # a missing or non-MCAP bag is the error to report, before anything else
    info_file = bag.parent / "run.json"
    info = json.loads(info_file.read_text()) if info_file.exists() else {}
    configuration = configuration or info.get("configuration")
    if configuration is None:
        raise ValueError(f"no run.json beside {bag}: say which configuration to replay (--config)")
    cfg = CONFIGURATIONS[configuration]
    recorded = CONFIGURATIONS.get(info.get("configuration"))
    if recorded is not None and recorded.smoke != cfg.smoke:
        raise ValueError(f"{bag} was recorded {'with' if recorded.smoke else 'without'} smoke ({recorded.name}): "
                         f"{configuration} is scored {'with' if cfg.smoke else 'without'} it; replay it as a "
                         f"configuration {'with' if recorded.smoke else 'without'} smoke")
    world_path = str(world_path or info.get("world") or default_world_path())
    _check_recorded_world(bag, world_path, info)
    if model and not cfg.predictor:
        raise ValueError(f"--model: {configuration} runs no S2L-Net")
    if cfg.predictor and not model and info.get("model") and not Path(info["model"]).is_file():
        raise ValueError(f"{info['model']}: the S2L-Net weights {bag} was recorded with are not there (--model)")
    model = model or info.get("model")
    recorded_model = info.get("inputs", {}).get("model_sha256")
    weights = model or SHIPPED_WEIGHTS
    if cfg.predictor and recorded_model and _sha256(weights) != recorded_model:
        log.warning("replay: %s is not the S2L-Net the run in %s was recorded with: its results will differ "
                    "from the live run's", weights, bag)
    found = check_topics(bag, [
        ("/" + conventions.TOPIC_LIDAR_SCAN, "sensor_msgs/msg/LaserScan", "the LiDAR", True),
        ("/" + conventions.TOPIC_ODOM, "nav_msgs/msg/Odometry", "the odometry", True),
        ("/" + conventions.TOPIC_GROUND_TRUTH, "nav_msgs/msg/Odometry", "the truth to score against", True),
        (conventions.TOPIC_TF_STATIC, "tf2_msgs/msg/TFMessage", "the mountings", True),
        (conventions.TOPIC_TF, "tf2_msgs/msg/TFMessage", "the odometry's transform", False),
        ("/" + conventions.TOPIC_ENERGYSCAPE, "s2l_interfaces/msg/Energyscape", f"the sonar {configuration} predicts from",
         cfg.predictor),
        ("/" + conventions.TOPIC_SMOKE, "std_msgs/msg/Bool", f"the smoke detector {configuration} uses",
         cfg.use_smoke_detector),
    ])
    players: list[PlayerNode] = []

    def source(h: Harness) -> PlayerNode:
        players.append(h.add(PlayerNode, bag=str(bag), topics=list(REPLAYED_TOPICS),
                             exclude_transforms_from=[conventions.FRAME_MAP]))
        return players[-1]

    scans = found["/" + conventions.TOPIC_LIDAR_SCAN]
    result = _execute(cfg, world_path, info.get("seed", 0), source, out_dir, False, None, progress, model,
                      scans.count)
    result.bag_problems = players[0].contents.problems
    return result


def _check_recorded_world(bag: Path, world_path: str, info: dict) -> None:
    """The world to score a replay in has the walls and smoke of the one its bag was recorded in
    (run.json: the file, where it is still there, else the file's content)."""
    recorded, recorded_sha = info.get("world"), info.get("inputs", {}).get("world_sha256")
    if not recorded_sha or _sha256(world_path) == recorded_sha:
        return
    if recorded and Path(recorded).is_file():
        if world_hash(load_world(recorded)) == world_hash(load_world(world_path)):
            return
        why = "its walls or smoke differ"
    else:
        why = "its content differs, and the recording's file is gone to compare walls and smoke"
    raise ValueError(f"{world_path} is not the world {bag} was recorded in ({recorded}): {why}; its truth would be "
                     "scored against other walls (give --world the recording's world)")


@dataclass
class BagSlamResult:
    slam: object  # the Slam core at the end of the bag
    rejected: int  # scans it dropped (malformed, out of order)
    latency: dict  # slam_node's time per scan (its /diagnostics summary)
    wall_s: float
    odometry_messages: int  # odometry poses slam_node took (messages or transforms)
    scans_without_odometry: int  # scans it took while odometry came, none of it near their stamps
    loop_closures: int
    resumed_poses: int  # the path's poses from resume_state, before the bag's
    bag_problems: list[str]  # damage that ended the playback early (a truncated file, say)


def slam_on_bag(bag: str | Path, parameters: dict, progress: bool = True) -> BagSlamResult:
    """slam_node alone on a recorded robot's bag, lock-step and as fast as it goes: the bag's
    scans, odometry (or /tf odom -> base frame) and static transforms played into it; a map ->
    odom of the recording's own SLAM is not. `parameters`: slam_node's, with its scan_topic and
    odom_topic absolute, as the bag names them."""
    mcap_files(bag)  # a missing or non-MCAP bag is the error to report, before anything else
    found = check_topics(bag, [(parameters["scan_topic"], "sensor_msgs/msg/LaserScan", "--scan-topic", True),
                                (parameters["odom_topic"], "nav_msgs/msg/Odometry", "--odom-topic", False)])
    topics = [parameters["scan_topic"], parameters["odom_topic"], conventions.TOPIC_TF, conventions.TOPIC_TF_STATIC]
    t0 = time.perf_counter()
    with Harness() as h:
        player = h.add(PlayerNode, bag=str(bag), topics=topics, static_first=True,
                       exclude_transforms_from=[parameters.get("map_frame", conventions.FRAME_MAP)])
        # no /map on the way: nothing listens, and in lock-step each redraw holds the bag up
        # (on the Intel log, 530 of them took 95 % of the time); the caller draws the last
        slam = h.add(SlamNode, **{**parameters, "map_update_interval": math.inf})
        slam.latency = LatencyMeter(window=None)  # every scan's time, for the report
        _run(h, "slam-bag", " scans", progress, total=found[parameters["scan_topic"]].count,
             done=lambda: slam.scans_received)
    return BagSlamResult(slam.slam, slam.rejected, slam.latency.summary(), time.perf_counter() - t0,
                         slam.odometry_messages, slam.scans_without_odometry, slam.loop_closures,
                         slam.resumed_poses, player.contents.problems)


def _execute(cfg, world_path, seed, add_source, out_dir, record, max_steps, progress, model, total) -> RunResult:
    world = load_world(world_path)
    out = Path(out_dir) if out_dir else None
    t0 = time.perf_counter()
    with Harness() as h:
        add_source(h)
        if cfg.predictor:
            h.add(PredictorNode, **({"model": str(model)} if model else {}))
        h.add(SelectorNode, mode=cfg.selector_mode, use_smoke_detector=cfg.use_smoke_detector,
              drop_weak_echoes=cfg.fog_filter)
        slam = h.add(SlamNode)
        if record:
            if out is None:
                raise ValueError("recording needs an output directory")
            # Everything but the viewers' copy of the energyscape, which is the energyscape again.
            exclude = (*RecorderConfig().exclude, conventions.TOPIC_ENERGYSCAPE_IMAGE)
            h.add(RecorderNode, output=str(out / "bag"), exclude=list(exclude))
        truth = h.collect(conventions.TOPIC_GROUND_TRUTH, Odometry)
        odometry = h.collect(conventions.TOPIC_ODOM, Odometry)
        states = h.collect(conventions.TOPIC_SELECTOR_STATE, SelectorState)
        transforms = h.collect(conventions.TOPIC_TF, TFMessage)
        _run(h, f"{cfg.name} seed {seed}", " scans", progress, max_steps, total)
        final_stamps, final_poses = slam.slam.path()
        grid = slam.slam.occupancy_grid()
    wall_s = time.perf_counter() - t0
    if not truth:
        raise ValueError(f"{cfg.name} on {world_path}: no ground truth to score: the run ended before its first "
                         f"scan (a route within the robot's waypoint radius of its start?), or the bag holds no "
                         f"{conventions.TOPIC_GROUND_TRUTH}")

    sim_config = SimConfig()
    truth_stamps = np.array([stamp_to_seconds(m.header.stamp) for m in truth])
    truth_world = np.array([odometry_to_pose(m) for m in truth]).reshape(-1, 3)
    online_stamps, online_poses = online_estimate(odometry, transforms)
    smoke = [region.polygon for region in world.smoke] if cfg.smoke else []
    traj = trajectory_metrics(
        truth_stamps, truth_world, world.start, online_stamps, online_poses, final_stamps, final_poses, smoke
    )
    walls = visible_wall_points(world.segments, truth_world, sim_config.lidar.mount, sim_config.lidar.max_range)
    occupied = occupied_points(grid.probabilities(), grid.observed, grid.origin, grid.resolution)
    mapm = map_metrics(occupied, world.start, walls)
    metrics = {
        **dataclasses.asdict(traj),
        **dataclasses.asdict(mapm),
        "scans_total": len(truth),
        "scans_predicted": sum(s.source in (SelectorState.SOURCE_PREDICTED, SelectorState.SOURCE_FUSED) for s in states),
        "switches": states[-1].switches if states else 0,
    }
    result = RunResult(
        cfg.name, seed, cfg.smoke, len(truth), wall_s, metrics, final_stamps, final_poses, online_poses,
        anchor(world.start, truth_world), grid,
    )
    if out is not None:
        write_outputs(result, out)
    return result


def write_outputs(result: RunResult, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_map_server(result.grid, out / "map")
    write_map_png(result.grid, out / "map.png")
    write_tum(out / "trajectory.tum", result.final_stamps, result.final_poses)
    result.save(out)


def online_estimate(odometry: list[Odometry], transforms: list[TFMessage]) -> tuple[np.ndarray, np.ndarray]:
    """What the robot believes at each odometry stamp: the latest map->odom the SLAM had
    published by then (identity before the first), composed with the odometry."""
    stamps = np.array([stamp_to_seconds(m.header.stamp) for m in odometry])
    odom = np.array([odometry_to_pose(m) for m in odometry]).reshape(-1, 3)
    corrections = [
        (stamp_to_seconds(t.header.stamp), transform_to_pose(t))
        for msg in transforms
        for t in msg.transforms
        if t.header.frame_id == conventions.FRAME_MAP and t.child_frame_id == conventions.FRAME_ODOM
    ]
    map_to_odom = np.zeros((len(stamps), 3))
    if corrections:
        c_stamps = np.array([c[0] for c in corrections])
        c_poses = np.array([c[1] for c in corrections])
        latest = np.searchsorted(c_stamps, stamps, side="right") - 1
        map_to_odom[latest >= 0] = c_poses[latest[latest >= 0]]
    return stamps, compose(map_to_odom, odom)


def _run(h: Harness, description: str, unit: str, progress: bool, steps: int | None = None,
         total: int | None = None, done: Callable[[], int] | None = None) -> None:
    """Run the harness's drivers to their end (or `steps` ticks), with a progress bar counting
    ticks, or `done()` out of `total` where given."""
    if not progress:
        h.run(steps=steps)
        return
    from tqdm import tqdm

    with tqdm(desc=description, unit=unit, total=total or steps, leave=False) as bar:
        h.run(steps=steps, progress=lambda n: bar.update((done() if done else n) - bar.n))


def bench(quick: bool = False, model: str | Path | None = None) -> dict:
    """graph.realtime_factor: simulated seconds per wall-clock second of the whole default
    scenario (s2l_smoke: simulator with sonar, predictor, selector, SLAM) in lock-step (quick:
    its first 100 scans; model: S2L-Net weights, default the shipped ones)."""
    result = run("s2l_smoke", max_steps=100 if quick else None, progress=False, model=model)
    sim_seconds = result.scans / SimConfig().lidar.rate_hz
    return {"realtime_factor": sim_seconds / result.wall_s}
