"""`s2l demo`: the main job — the smoke-room scenario on the office world (or another), recorded."""

from __future__ import annotations

DEFAULT_CONFIGURATION = "s2l_smoke"


def register(sub) -> None:
    from s2l_slam.commands import add_max_steps_option, add_model_option, seed, world_file
    from s2l_slam.configurations import CONFIGURATIONS

    p = sub.add_parser("demo", help="the smoke-room scenario on the office world: bag, map, trajectory, metrics, figure")
    p.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--config", default=DEFAULT_CONFIGURATION, choices=list(CONFIGURATIONS))
    p.add_argument("--no-bag", action="store_true", help="do not record the rosbag2 bag")
    p.add_argument("--world", type=world_file,
                   help="world YAML or a shipped world's name (default: the office); its bag replays with `s2l replay`")
    add_model_option(p)
    add_max_steps_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import math
    import shutil
    import sys
    from pathlib import Path

    from s2l_slam.bag.io import written_here
    from s2l_slam.commands import check_model_for_world, check_outputs
    from s2l_slam.configurations import CONFIGURATIONS
    from s2l_slam.evaluation.figures import plot_runs
    from s2l_slam.pipeline import run as run_once
    from s2l_slam.sim.scenario import SimConfig, route_notes
    from s2l_slam.sim.world import default_world_path, load_world, route_meets_smoke

    out = Path(args.out)
    check_outputs([out / "metrics.json", out / "figure.png"])
    world_path = args.world or str(default_world_path())
    world = load_world(world_path)  # a malformed file is the error to report, before anything is removed
    if CONFIGURATIONS[args.config].predictor:
        check_model_for_world("demo", args.model, world, world_path)
    elif args.model:
        raise ValueError(f"--model: {args.config} runs no S2L-Net")
    about, warnings = route_notes(world, SimConfig(), args.max_steps)
    print(f"demo: {about}", file=sys.stderr)
    for warning in [*warnings, *([] if route_meets_smoke(world) else ["the route never enters the world's smoke"])]:
        print(f"demo: warning: {warning}", file=sys.stderr)
    if (out / "bag").exists():
        if not written_here(out / "bag"):
            raise ValueError(f"{out / 'bag'} is there and is not a bag s2l recorded: choose another --out, or move it")
        shutil.rmtree(out / "bag")  # a demo run replaces the previous one (with --no-bag too: it is not this run's)
    result = run_once(args.config, world_path=world_path, seed=args.seed, out_dir=out, record=not args.no_bag,
                      model=args.model, max_steps=args.max_steps)
    plot_runs([result], world, out / "figure.png")
    m = result.metrics
    print(f"{args.config}: {result.scans} scans in {result.wall_s:.0f} s")
    in_smoke = m["max_error_in_smoke_m"]
    print(f"  online ATE {m['ate_rmse_m']:.3f} m, final ATE {m['final_ate_rmse_m']:.3f} m, "
          + (f"max error in smoke {in_smoke:.3f} m" if math.isfinite(in_smoke) else "the robot was never in smoke"))
    print(f"  map F1 {m['map_f1']:.3f} (precision {m['map_precision']:.3f}, recall {m['map_recall']:.3f})")
    print(f"  {m['scans_predicted']} of {m['scans_total']} scans predicted from the sonar, {m['switches']} switches")
    if not args.no_bag:
        size = sum(f.stat().st_size for f in (out / "bag").iterdir())
        print(f"  bag: {out / 'bag'} ({size / 1e6:.0f} MB)")
    print(f"  wrote {out}/: {'' if args.no_bag else 'bag/, '}map.pgm, map.yaml, map.png, trajectory.tum, metrics.json, figure.png")
    return 0
