"""`s2l experiment`: the paper's comparison, configuration by configuration, over seeds."""

from __future__ import annotations


def register(sub) -> None:
    from s2l_slam.commands import add_max_steps_option, add_model_option, seed_list, world_file
    from s2l_slam.configurations import CONFIGURATIONS

    p = sub.add_parser("experiment", help="run the configurations over seeds: metrics.json + figure.png")
    p.add_argument("--world", type=world_file, help="world YAML (default: the shipped office world)")
    p.add_argument("--seeds", type=seed_list, default=[0, 1, 2, 3, 4], help="comma-separated seeds (default 0,1,2,3,4)")
    p.add_argument("--configs", nargs="+", default=list(CONFIGURATIONS), choices=list(CONFIGURATIONS), metavar="NAME",
                   help=f"configurations (default all: {', '.join(CONFIGURATIONS)})")
    p.add_argument("--out", default="out/experiment", help="output directory")
    add_model_option(p)
    add_max_steps_option(p)
    p.add_argument("--force", action="store_true",
                   help="rerun every run (default: a complete run under --out is reused when it was made by the "
                        "same code and numeric libraries, from the same world file, weights (for the S2L "
                        "configurations), seed and --max-steps)")
    p.set_defaults(func=run, kept="the finished runs under --out are kept, and the same command reuses them")


def run(args) -> int:
    import sys
    from pathlib import Path

    import numpy as np

    from s2l_slam.commands import check_model_for_world, given_twice
    from s2l_slam.configurations import CONFIGURATIONS
    from s2l_slam.evaluation.figures import plot_runs
    from s2l_slam.jsonio import to_json
    from s2l_slam.pipeline import RunResult, run_inputs
    from s2l_slam.pipeline import run as run_once
    from s2l_slam.sim.scenario import SimConfig, route_notes
    from s2l_slam.sim.world import default_world_path, load_world, route_meets_smoke

    seeds = args.seeds  # parsed and checked by seed_list
    twice = given_twice(args.configs)
    if twice:
        raise ValueError(f"--configs: {twice[0]} is given twice")
    world_path = args.world or str(default_world_path())
    world = load_world(world_path)
    summary = {"world": world_path, "seeds": seeds, "max_steps": args.max_steps}  # null: the whole route
    if any(CONFIGURATIONS[name].predictor for name in args.configs):
        summary["world_in_model_training"] = check_model_for_world("experiment", args.model, world, world_path)
    elif args.model:
        raise ValueError(f"--model: none of {', '.join(args.configs)} runs S2L-Net")
    if any(CONFIGURATIONS[name].smoke for name in args.configs) and not route_meets_smoke(world):
        print(f"experiment: warning: the route of {world_path} never enters its smoke: the smoke configurations' "
              "largest error in smoke is null and their time to recover 0: they say nothing", file=sys.stderr)
    about, warnings = route_notes(world, SimConfig(), args.max_steps)
    cut = f", each cut at {args.max_steps} scans" if args.max_steps else ""
    print(f"experiment: {about}; {len(args.configs) * len(seeds)} runs{cut}", file=sys.stderr)
    for warning in warnings:
        print(f"experiment: warning: {warning}", file=sys.stderr)
    out = Path(args.out)
    per_config: dict[str, list[dict]] = {}
    first_seed = []
    out.mkdir(parents=True, exist_ok=True)
    for name in args.configs:
        for seed in seeds:
            run_dir = out / name / f"seed{seed}"
            reused = not args.force and _recorded_inputs(run_dir) == run_inputs(name, world_path, seed, args.model,
                                                                                args.max_steps)
            if reused:
                result = RunResult.load(run_dir)
            else:
                result = run_once(name, world_path=world_path, seed=seed, out_dir=run_dir, model=args.model,
                                  max_steps=args.max_steps)
            per_config.setdefault(name, []).append(result.metrics)
            if seed == seeds[0]:
                first_seed.append(result)
            print(f"{name} seed {seed}: ATE {result.metrics['ate_rmse_m']:.3f} m, "
                  f"map F1 {result.metrics['map_f1']:.3f} ({'reused, ' if reused else ''}{result.wall_s:.0f} s)",
                  flush=True)
    summary["configs"] = {}
    for name, runs in per_config.items():
        # a seed whose metric is undefined (a recovery that never came) leaves the mean and the
        # extremes undefined too, rather than a summary of the other seeds; min is the worst seed
        # of the scores where higher is better (map_f1)
        summary["configs"][name] = {
            key: {
                "mean": float(np.mean([r[key] for r in runs])),
                "max": float(np.max([r[key] for r in runs])),
                "min": float(np.min([r[key] for r in runs])),
                "per_seed": [r[key] for r in runs],
            }
            for key in runs[0]
        }
    (out / "metrics.json").write_text(to_json(summary, indent=2) + "\n")
    plot_runs(first_seed, world, out / "figure.png", title=f"{world.name}, seed {seeds[0]}")
    print(f"wrote {out / 'metrics.json'} and {out / 'figure.png'}")
    return 0


def _recorded_inputs(run_dir) -> dict | None:
    """The inputs a complete run under run_dir was made with (run.json is written last)."""
    import json

    try:
        return json.loads((run_dir / "run.json").read_text()).get("inputs")
    except (OSError, ValueError, AttributeError):
        return None
