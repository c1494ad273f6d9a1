"""`s2l replay BAG`: run recorded sensor data through fresh processing nodes again."""

from __future__ import annotations


def register(sub) -> None:
    from s2l_slam.commands import add_model_option, world_file
    from s2l_slam.configurations import CONFIGURATIONS

    p = sub.add_parser(
        "replay",
        help="publish a bag's sensors, odometry and static TF (not its /clock, /scan, /map, /path or map->odom) "
        "into fresh nodes, lock-step, and evaluate",
    )
    p.add_argument("bag", help="a bag recorded by `s2l demo` (or any bag with the simulator's topics)")
    p.add_argument("--config", choices=list(CONFIGURATIONS), help="configuration (default: from run.json beside the bag)")
    p.add_argument("--world", type=world_file, help="world YAML of the evaluation (default: from run.json, else the office world)")
    p.add_argument("--out", default="out/replay", help="output directory")
    add_model_option(p, default="the one the bag was recorded with, from run.json, else the shipped model")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    from pathlib import Path

    from s2l_slam.commands import check_outputs
    from s2l_slam.jsonio import to_json
    from s2l_slam.pipeline import replay

    out = Path(args.out)
    check_outputs([out / "metrics.json", out / "map.pgm"], inputs=[args.bag])
    result = replay(args.bag, configuration=args.config, world_path=args.world, out_dir=out, model=args.model)
    print(to_json({"configuration": result.configuration, **result.metrics, "bag_problems": result.bag_problems},
                  indent=2))
    print(f"wrote {out}/")
    for problem in result.bag_problems:
        print(f"s2l replay: the bag is damaged, and the replay ended early ({result.scans} scans): {problem}",
              file=sys.stderr)
    return 1 if result.bag_problems else 0
