"""`s2l experiment`: the paper's comparison, configuration by configuration, over seeds."""

from __future__ import annotations


def register(sub) -> None:
    from s2l_slam.pipeline import CONFIGURATIONS

    p = sub.add_parser("experiment", help="run the configurations over seeds: metrics.json + figure.png")
    p.add_argument("--world", help="world YAML (default: the shipped office world)")
    p.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated seeds (default 0,1,2,3,4)")
    p.add_argument("--configs", nargs="*", default=list(CONFIGURATIONS), choices=list(CONFIGURATIONS), metavar="NAME",
                   help=f"configurations (default all: {', '.join(CONFIGURATIONS)})")
    p.add_argument("--out", default="out/experiment", help="output directory")
    p.add_argument("--model", help="S2L-Net weights (default: the shipped model)")
    p.add_argument("--force", action="store_true",
                   help="rerun every run (default: a run already complete under --out for this world is reused)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import os
    from pathlib import Path

    import numpy as np

    from s2l_slam.evaluation.figures import plot_runs
    from s2l_slam.pipeline import RunResult
    from s2l_slam.pipeline import run as run_once
    from s2l_slam.sim.world import default_world_path, load_world

    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    world_path = args.world or str(default_world_path())
    world = load_world(world_path)
    out = Path(args.out)
    per_config: dict[str, list[dict]] = {}
    first_seed = []
    # Runs already under --out are reused only if they were made with this world and model.
    inputs = {"world": world_path, "model": args.model or "shipped"}
    inputs_file = out / "inputs.json"
    reuse = not args.force and inputs_file.exists() and json.loads(inputs_file.read_text()) == inputs
    out.mkdir(parents=True, exist_ok=True)
    for name in args.configs:
        for seed in seeds:
            run_dir = out / name / f"seed{seed}"
            if reuse and (run_dir / "run.json").exists():  # written last: the run is complete
                result = RunResult.load(run_dir)
            else:
                result = run_once(name, world_path=world_path, seed=seed, out_dir=run_dir, model=args.model)
            per_config.setdefault(name, []).append(result.metrics)
            if seed == seeds[0]:
                first_seed.append(result)
            print(f"{name} seed {seed}: ATE {result.metrics['ate_rmse_m']:.3f} m, "
                  f"map F1 {result.metrics['map_f1']:.3f} ({result.wall_s:.0f} s)", flush=True)
    summary = {"world": world_path, "seeds": seeds, "configs": {}}
    for name, runs in per_config.items():
        summary["configs"][name] = {
            key: {
                "mean": float(np.nanmean([r[key] for r in runs])),
                "max": float(np.nanmax([r[key] for r in runs])),
                "per_seed": [r[key] for r in runs],
            }
            for key in runs[0]
        }
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    # Recorded once every run is complete, so an interrupted run is never mistaken for this one.
    tmp = inputs_file.with_suffix(f".{os.getpid()}.tmp")  # atomic: a parallel run may be reading it
    tmp.write_text(json.dumps(inputs) + "\n")
    tmp.replace(inputs_file)
    plot_runs(first_seed, world, out / "figure.png", title=f"{world.name}, seed {seeds[0]}")
    print(f"wrote {out / 'metrics.json'} and {out / 'figure.png'}")
    return 0
