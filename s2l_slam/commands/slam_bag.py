"""`s2l slam-bag BAG [--truth TUM] [--config YAML] [--resume STATE [--start-pose X Y YAW]] [--out DIR]
--json OUT`: slam_node on a recorded robot's rosbag2 (MCAP) bag, lock-step and as fast as it goes;
writes the TUM trajectory, the map (PGM + YAML + PNG), the SLAM's state (to map the next
session's bag onto) and, against a ground-truth TUM trajectory, the ATE."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("slam-bag", help="run slam_node on a recorded robot's bag (scans, odometry, TF) and "
                       "score it against a ground-truth trajectory")
    p.add_argument("bag", metavar="BAG", help="rosbag2 bag with MCAP storage (folder or .mcap file); convert a "
                   "ROS 1 bag or an sqlite3 one first: rosbags-convert --src IN --dst OUT --dst-storage mcap")
    # each of these four, given, overrides --config; else --config's or slam_node's default
    p.add_argument("--scan-topic", help="LaserScan topic (default: /scan)")
    p.add_argument("--odom-topic", help="Odometry topic (default: /odom); where the bag has none, /tf odom -> the "
                   "base frame (or a frame /tf_static connects to it)")
    p.add_argument("--base-frame", help="the robot's frame (default: base_link)")
    p.add_argument("--odom-frame", help="the odometry's frame (default: odom)")
    p.add_argument("--config", metavar="YAML", help="slam_node's parameter file (default: config/slam.yaml's values)")
    p.add_argument("--resume", metavar="STATE", help="go on mapping from a state.npz an earlier run wrote (a bag "
                   "recorded after that run's; slam_node's resume_state)")
    p.add_argument("--start-pose", nargs=3, type=float, metavar=("X", "Y", "YAW"),
                   help="the robot's pose in the map (m, m, rad) at the bag's first scan, where its odometry "
                   "restarted since the resumed run (slam_node's map_start_pose); searched for within "
                   "loop_search_linear_window / loop_search_angular_window (1.5 m / 0.5 rad by default)")
    p.add_argument("--truth", metavar="TUM", help="ground-truth trajectory (TUM: stamp x y z qx qy qz qw)")
    p.add_argument("--max-dt", type=float, default=0.05, help="largest stamp offset of a truth pose's match (s)")
    p.add_argument("--out", metavar="DIR", default="out/slam_bag", help="output folder")
    p.add_argument("--json", required=True, metavar="OUT", help="metrics JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    from pathlib import Path

    from s2l_slam.commands import SLAM_OUTPUTS, check_outputs
    from s2l_slam.config import as_dict, load_ros_yaml
    from s2l_slam.evaluation.figures import plot_path_on_map
    from s2l_slam.jsonio import to_json
    from s2l_slam.nodes.slam_node import SlamNodeConfig
    from s2l_slam.pipeline import slam_on_bag
    from s2l_slam.slam.config import NODE_NAME, SlamConfig, load_slam_config
    from s2l_slam.slam.io import read_tum, write_map_png, write_map_server, write_tum

    slam, node = SlamConfig(), SlamNodeConfig()
    if args.config:
        slam = load_slam_config(args.config, SlamNodeConfig)
        node = load_ros_yaml(SlamNodeConfig, args.config, NODE_NAME, beside=SlamConfig)
    given = {"scan_topic": args.scan_topic, "odom_topic": args.odom_topic, "base_frame": args.base_frame,
             "odom_frame": args.odom_frame, "resume_state": args.resume, "map_start_pose": args.start_pose}
    parameters = {**as_dict(slam), **as_dict(node), **{k: v for k, v in given.items() if v is not None}}
    for topic in ("scan_topic", "odom_topic"):  # absolute, as the bag names its topics
        parameters[topic] = "/" + parameters[topic].lstrip("/")
    out = Path(args.out)
    # before the run, the errors it would otherwise end in
    # the state --resume read may be written over by the state it has become (mapping goes on)
    in_place = args.resume and Path(args.resume).resolve() == (out / "state.npz").resolve()
    check_outputs([out / name for name in (*SLAM_OUTPUTS, "state.npz")] + [Path(args.json)],
                  inputs=[args.bag, args.truth, args.config, None if in_place else args.resume])
    truth = read_tum(args.truth) if args.truth else None
    if truth is not None:
        _check_truth_clock(args.bag, parameters["scan_topic"], truth, args.max_dt)

    result = slam_on_bag(args.bag, parameters)  # (a state --resume cannot load is its error before the playback)
    resumed = result.resumed_poses
    stamps, poses = result.slam.path()  # a pose for every scan slam_node took (after the resumed run's)
    if len(stamps) == resumed:
        why = f"{result.rejected} dropped: see the warnings above" if result.rejected else "the bag holds no message on it"
        if resumed and result.rejected:
            why += f"; were they recorded before the last scan of {args.resume}?"
        raise ValueError(f"{args.bag}: slam_node took none of its {parameters['scan_topic']} scans ({why})")
    if result.rejected > len(stamps) - resumed:
        print(f"slam-bag: warning: {result.rejected} of the bag's {result.rejected + len(stamps) - resumed} scans dropped "
              "(see the warnings above); the results stand on the rest", file=sys.stderr)
    report = {
        "scans": len(stamps) - resumed,
        "scans_resumed": resumed,  # poses from --resume's state, before this bag's (trajectory.tum holds both)
        "scans_dropped": result.rejected,
        "odometry_messages": result.odometry_messages,  # 0: scan matching alone
        "scans_without_odometry": result.scans_without_odometry,  # all of them: odometry on another clock
        "bag_problems": result.bag_problems,  # where the bag's damage ended the playback early
        "keyframes": len(result.slam.keyframes),
        "loop_closures": result.loop_closures,
        "wall_s": result.wall_s,
        "ms_per_scan_p50": result.latency["latency_ms_p50"],
        "ms_per_scan_p99": result.latency["latency_ms_p99"],
    }
    fitted_truth = None
    if truth is not None:  # paired before anything is written: a truth on another clock leaves no half output
        from s2l_slam.evaluation.metrics import align_se2, ate_against_truth, paired_with_truth

        estimate, paired_truth = paired_with_truth(stamps, poses, *truth, args.max_dt)
        report.update(ate_against_truth(estimate, paired_truth))
        fitted_truth = align_se2(paired_truth, estimate)  # drawn in the map frame
    grid = result.slam.occupancy_grid()
    write_tum(out / "trajectory.tum", stamps, poses)
    result.slam.save_state(out / "state.npz")
    write_map_server(grid, out / "map")
    write_map_png(grid, out / "map.png")
    plot_path_on_map(grid, poses, out / "map_path.png", fitted_truth, title=Path(args.bag).name)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(to_json(report, indent=2) + "\n")
    print(to_json(report, indent=2))
    print(f"wrote {out}/")
    return 0


def _check_truth_clock(bag, scan_topic: str, truth, max_dt: float) -> None:
    """Before the playback (minutes, on a long bag): the scans' stamps pair with the truth's, as
    the scoring will pair the poses (a truth on another clock is one error now, not after it).
    A scan topic that is missing, of another type or empty is left to slam_on_bag to name."""
    import numpy as np
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import LaserScan

    from s2l_slam.bag.io import bag_topics, read_topic
    from s2l_slam.evaluation.metrics import paired_with_truth
    from s2l_slam.nodes.messages import stamp_to_seconds

    info = bag_topics(bag).get(scan_topic)
    if info is None or info.msgtype != "sensor_msgs/msg/LaserScan":
        return
    stamps = [stamp_to_seconds(deserialize_message(m.data, LaserScan).header.stamp) for m in read_topic(bag, scan_topic)]
    if stamps:
        paired_with_truth(stamps, np.zeros((len(stamps), 3)), *truth, max_dt)
