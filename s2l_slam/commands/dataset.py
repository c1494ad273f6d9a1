"""`s2l dataset`: paired sonar/LiDAR samples for S2L-Net, and a Fig. 2-style drawing of one.

  s2l dataset --worlds N --samples-per-world M --seed S --out DIR [--workers 2] [--sim-config FILE]
              [--extra-noise-db DB]
  s2l dataset --draw DIR --index I --out PNG
  s2l dataset --from-bag BAG [BAG ...] --out DIR [--lidar-topic T] [--energyscape-topic T] [--smoke-topic T]
              [--base-frame F] [--max-dt S]
"""

from __future__ import annotations


def register(sub) -> None:
    from s2l_slam.commands import seed

    p = sub.add_parser("dataset", help="generate paired energyscape / LiDAR samples, or draw one")
    p.add_argument("--worlds", type=int, help="number of generated worlds")
    p.add_argument("--samples-per-world", type=int, help="random poses per world")
    p.add_argument("--seed", type=seed, help="dataset seed (worlds, poses and noise follow from it; default 0)")
    p.add_argument("--out", required=True, help="dataset directory, or the PNG with --draw")
    p.add_argument("--workers", type=int, default=2, help="worker processes, one world per task")
    p.add_argument("--sim-config", metavar="FILE", help="sim_node parameter file whose 'sonar' section to use (default: built-in defaults, as config/sim.yaml)")
    p.add_argument("--extra-noise-db", type=float, default=0.0, metavar="DB",
                   help="half the worlds get a sonar noisier by a uniform random 0 to DB dB (default 0: all nominal)")
    p.add_argument("--draw", metavar="DIR", help="draw sample --index of this dataset to --out")
    p.add_argument("--from-bag", metavar="BAG", nargs="+", help="pair the energyscapes and LiDAR scans of recorded "
                   "bags instead, each bag one world (training holds whole bags out for validation)")
    bag = p.add_argument_group("with --from-bag")
    bag.add_argument("--lidar-topic", default="/lidar/scan", help="LaserScan topic (default /lidar/scan)")
    bag.add_argument("--energyscape-topic", default="/sonar/energyscape", help="Energyscape topic (default /sonar/energyscape)")
    bag.add_argument("--smoke-topic", default="/smoke_detected", help="std_msgs/Bool smoke flag (default /smoke_detected)")
    bag.add_argument("--base-frame", default="base_link", help="frame the /tf_static chains to both sensors start from")
    bag.add_argument("--max-dt", type=float, default=0.05, help="largest stamp gap of an energyscape and its scan (s)")
    p.add_argument("--index", type=int, default=0, help="sample to draw")
    p.set_defaults(func=run, kept="the worlds generated so far are kept, and the same command completes the dataset "
                                   "(a --from-bag run keeps nothing: remove its --out)")


def run(args) -> int:
    if args.draw:
        from s2l_slam.sim.dataset import load_sample

        draw_sample(load_sample(args.draw, args.index), args.out)
        print(f"dataset: drew sample {args.index} of {args.draw} to {args.out}")
        return 0
    if args.from_bag:
        from s2l_slam.bag.to_dataset import dataset_from_bags

        ignored = [option for option, value in (("--worlds", args.worlds), ("--samples-per-world", args.samples_per_world),
                                                ("--seed", args.seed), ("--sim-config", args.sim_config))
                   if value is not None] + (["--extra-noise-db"] if args.extra_noise_db else [])
        if ignored:
            raise ValueError(f"{', '.join(ignored)}: for generated worlds; a dataset --from-bag is made of the bags' samples")

        from pathlib import Path

        from s2l_slam.commands import given_twice

        if not args.max_dt > 0:
            raise ValueError(f"--max-dt must be > 0 s, got {args.max_dt}")
        twice = given_twice([str(Path(bag).resolve()) for bag in args.from_bag])
        if twice:
            raise ValueError(f"--from-bag: {twice[0]} is given twice")
        manifest = dataset_from_bags(args.from_bag, args.out, lidar_topic=args.lidar_topic,
                                    energyscape_topic=args.energyscape_topic, smoke_topic=args.smoke_topic,
                                    base_frame=args.base_frame, max_dt=args.max_dt)
        total = sum(s["n"] for s in manifest["shards"])
        print(f"dataset: {total} samples from {len(args.from_bag)} bag(s) in {args.out} (skipped: {manifest['skipped']})")
        return 0
    if args.worlds is None or args.samples_per_world is None:
        raise ValueError("--worlds and --samples-per-world are required (or --draw DIR)")
    if args.worlds < 1 or args.samples_per_world < 1 or args.workers < 1:
        raise ValueError("--worlds, --samples-per-world and --workers must be at least 1")
    if not 0.0 <= args.extra_noise_db < 60.0:
        raise ValueError(f"--extra-noise-db {args.extra_noise_db}: must be at least 0 and under 60 dB")
    from s2l_slam.sim.dataset import DatasetSpec, generate_dataset
    from s2l_slam.sim.scenario import load_sim_config
    from s2l_slam.sim.sonar import SonarConfig

    if args.sim_config:
        from s2l_slam.nodes.sim_node import SimNodeConfig

        sonar = load_sim_config(args.sim_config, SimNodeConfig).sonar
    else:
        sonar = SonarConfig()
    spec = DatasetSpec(args.worlds, args.samples_per_world, args.seed or 0, sonar=sonar, extra_noise_db=args.extra_noise_db)
    manifest = generate_dataset(spec, args.out, workers=args.workers)
    total = sum(s["n"] for s in manifest["shards"])
    print(f"dataset: {total} samples from {len(manifest['shards'])} worlds in {args.out}")
    return 0


def draw_sample(sample: dict, path) -> None:
    """The energyscape (azimuth x range) beside the scan it should predict, both in the sonar's
    frame, as in Fig. 2 of the S2L paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from s2l_slam import conventions

    scape = np.asarray(sample["energyscape"], dtype=np.float32)
    ranges = np.asarray(sample["ranges"], dtype=np.float64)
    az = np.degrees(conventions.azimuths())
    rmax = conventions.ENERGYSCAPE_RANGE_MAX
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.6))
    im = left.imshow(scape.T, origin="lower", aspect="auto", cmap="inferno",
                     extent=[az[0] - 0.5, az[-1] + 0.5, conventions.ENERGYSCAPE_RANGE_MIN, rmax])
    left.plot(az, np.where(np.isfinite(ranges), ranges, np.nan), ".", color="cyan", ms=2.5, label="LiDAR (target)")
    left.set(xlabel="azimuth (deg, CCW positive)", ylabel="range (m)", title="energyscape (dB)")
    left.invert_xaxis()  # left of the robot on the left, as seen from behind it
    left.legend(loc="upper right", fontsize=8)
    fig.colorbar(im, ax=left, label="dB")

    theta = conventions.azimuths()
    r = np.linspace(0.0, rmax, scape.shape[1] + 1)
    t_edges = np.concatenate([theta - np.radians(0.5), [theta[-1] + np.radians(0.5)]])
    tt, rr = np.meshgrid(t_edges, r, indexing="ij")
    # Robot frame drawn with x (forward) up and y (left) to the left.
    right.pcolormesh(-rr * np.sin(tt), rr * np.cos(tt), scape, cmap="inferno", shading="flat")
    hit = np.isfinite(ranges)
    right.plot(-ranges[hit] * np.sin(theta[hit]), ranges[hit] * np.cos(theta[hit]), ".", color="cyan", ms=3)
    right.plot(0, 0, "w^", ms=8)
    right.set(aspect="equal", xlim=(-rmax, rmax), ylim=(-0.2, rmax), xlabel="-y (m)", ylabel="x, forward (m)",
              title=f"sonar frame: scan to predict ({hit.sum()} of {len(hit)} beams return)")
    right.set_facecolor("black")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
