"""`s2l eval-net`: S2L-Net against the simple baseline on worlds it never saw in training."""

from __future__ import annotations

# The --perturb physics: what a real sonar differs by from the one the model was trained on.
PERTURBATIONS = {
    "speed_of_sound_plus_2pct": {"speed_of_sound_error": 0.02},
    "speed_of_sound_minus_2pct": {"speed_of_sound_error": -0.02},
    "snr_minus_10db": {"noise_rms_factor": 10 ** 0.5},
    "microphones_jittered_1mm": {"microphone_jitter": 0.001},
}


def register(sub) -> None:
    from s2l_slam.commands import positive_int, seed, world_file

    p = sub.add_parser("eval-net", help="S2L-Net and the baseline on held-out worlds (JSON)")
    p.add_argument("--model", help="weights (default: the shipped model)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--world", type=world_file, help="a world YAML (refused if the model was trained on it)")
    where.add_argument("--random-worlds", type=positive_int, default=10, metavar="N",
                       help="N freshly generated worlds (default 10)")
    where.add_argument("--data", metavar="DIR", help="a dataset from `s2l dataset` instead (say --from-bag of a "
                       "recording held out from training; refused if the model was trained on it)")
    p.add_argument("--perturb", action="store_true", help="also evaluate with shifted sonar physics")
    p.add_argument("--confidence-threshold", type=float, metavar="P",
                   help="score the scans at this confidence threshold (the predictor node's confidence_threshold, "
                        "0.95 in config/predictor.yaml) instead of the one fitted in training")
    p.add_argument("--samples", type=positive_int, default=500, help="samples in all (default 500)")
    p.add_argument("--seed", type=seed, default=12345, help="seed of the worlds, poses and noise")
    # net.predict.PRECISIONS, spelled out: importing it here would load torch for every command
    p.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                   help="inference precision (default auto: bfloat16 where the CPU has it natively)")
    p.add_argument("--json", required=True, metavar="OUT")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses
    from pathlib import Path

    import numpy as np
    import torch
    from tqdm import tqdm

    from s2l_slam.commands import check_outputs
    from s2l_slam.net.evaluate import evaluate
    from s2l_slam.net.predict import DEFAULT_THREADS
    from s2l_slam.net.weights import SHIPPED_WEIGHTS, convert_config_of, energyscape_mismatch, load_weights, seen_world_hashes
    from s2l_slam.sim.dataset import make_samples, random_poses, world_seed
    from s2l_slam.sim.generator import generate_world
    from s2l_slam.sim.sonar import Sonar
    from s2l_slam.sim.world import load_world, world_hash

    model_path = Path(args.model) if args.model else SHIPPED_WEIGHTS
    data_files = sorted(Path(args.data).glob("*")) if args.data else []
    check_outputs([args.json], inputs=[model_path, args.world, *data_files])  # before the work, not after
    torch.set_num_threads(DEFAULT_THREADS)  # as the predictor node runs it
    model, training = load_weights(model_path)
    convert = convert_config_of(training)
    if args.confidence_threshold is not None:
        if not 0.0 <= args.confidence_threshold <= 1.0:
            raise ValueError(f"--confidence-threshold must be a probability, got {args.confidence_threshold}")
        convert = dataclasses.replace(convert, threshold=args.confidence_threshold)
    seen = seen_world_hashes(training)
    if args.data:
        if args.perturb:
            raise ValueError("--perturb shifts the simulated sonar's physics: it needs worlds, not --data")
        energyscapes, ranges, worlds = _dataset_samples(args.data, args.samples, seen, training, model_path)
        report = {"model": str(model_path), "dataset": str(args.data), "worlds": worlds, "samples": int(len(ranges)),
                  **evaluate(model, energyscapes, ranges, convert, precision=args.precision)}
        return _write(report, args.json)
    if args.world:
        worlds = [load_world(args.world)]
    else:
        worlds = [generate_world(world_seed(args.seed, i)) for i in range(args.random_worlds)]
    for world in worlds:
        if world_hash(world) in seen:
            raise ValueError(
                f"{args.world or f'generated world {world.name}'} was used to train {model_path} "
                "(its hash is in the training record): evaluate on a world the model never saw"
                + ("" if args.world else f" (another --seed than {args.seed}: the training dataset's seed makes its worlds)")
            )
    per_world = np.diff(np.linspace(0, args.samples, len(worlds) + 1).round().astype(int))
    sonar_config = _trained_sonar(training, model_path)
    mismatch = energyscape_mismatch(training, Sonar(sonar_config).metadata.axes)
    if mismatch:
        raise ValueError(f"{model_path} was trained on energyscapes other than its sonar makes here: {mismatch}")

    def samples(config):
        rng = np.random.default_rng(args.seed)  # the same poses and noise for every physics
        sonar = Sonar(config)
        pairs = [make_samples(w, random_poses(w, n, rng), sonar, rng) for w, n in tqdm(list(zip(worlds, per_world)), desc="eval-net", unit="world")]
        return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])

    energyscapes, ranges = samples(sonar_config)
    report = {
        "model": str(model_path),
        "worlds": [{"name": w.name, "hash": world_hash(w)} for w in worlds],
        "samples": int(len(ranges)),
        **evaluate(model, energyscapes, ranges, convert, precision=args.precision),
    }
    if args.perturb:
        report["perturbed"] = {}
        for name, change in PERTURBATIONS.items():
            if "noise_rms_factor" in change:
                change = {"noise_rms": sonar_config.noise_rms * change["noise_rms_factor"]}
            es, r = samples(dataclasses.replace(sonar_config, **change))
            report["perturbed"][name] = evaluate(model, es, r, convert, latency_repeats=5,
                                                     precision=args.precision)
    return _write(report, args.json)


def _write(report: dict, path) -> int:
    from pathlib import Path

    from s2l_slam.jsonio import to_json

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(to_json(report, indent=2) + "\n")
    keys = ("within_10cm", "baseline_within_10cm", "within_10cm_by_range", "detect_f1", "no_return_recall",
            "chamfer_m", "latency_ms_p50", "precision")
    print(to_json({k: report.get(k) for k in keys}, indent=2))
    return 0


def _dataset_samples(data_dir, limit: int, seen: set, training: dict, model_path):
    """`limit` samples spread evenly over a dataset the model never trained on (so over all of
    its worlds, each a recording, say), checked against the energyscapes it was trained on:
    (energyscapes (n, A, R) dB, ranges (n, A), their worlds)."""
    import numpy as np

    from s2l_slam.conventions import EnergyscapeAxes
    from s2l_slam.net.data import ShardDataset, read_manifest
    from s2l_slam.net.weights import energyscape_mismatch

    manifest = read_manifest(data_dir)
    import sys

    worlds = [w for w in manifest.worlds if w]  # (a dataset still being written lists its unfinished ones as null)
    trained = [w for w in worlds if {w["hash"], w.get("simulated_world")} & seen]
    if trained:
        raise ValueError(f"{data_dir}: {len(trained)} of its worlds were used to train {model_path} (their hashes are "
                         "in the training record): evaluate on data the model never saw")
    mismatch = energyscape_mismatch(training, EnergyscapeAxes.from_record(manifest.energyscape))
    if mismatch:
        raise ValueError(f"{data_dir}: its energyscapes are not those {model_path} was trained on: {mismatch}")
    dataset = ShardDataset(manifest)
    if limit > len(dataset):
        print(f"eval-net: {data_dir} holds {len(dataset)} samples, fewer than --samples {limit}: scoring them all",
              file=sys.stderr)
    chosen = np.linspace(0, len(dataset) - 1, min(limit, len(dataset))).round().astype(int)  # distinct: step >= 1
    picked = [dataset[int(i)] for i in chosen]
    energyscapes = np.stack([e.numpy().astype(np.float32) for e, _, _ in picked])
    seeds = {int(s) for shard in np.unique(dataset.index[chosen, 0]) for s in manifest.shards[int(shard)]["world_seeds"]}
    return energyscapes, np.stack([r.numpy() for _, _, r in picked]), [w for w in worlds if w["seed"] in seeds]


def _trained_sonar(training: dict, model_path):
    """The simulated sonar the model's dataset was made with (its training record), so that it
    is scored on the energyscapes it learnt; the default one where the record has none (a
    model trained on a recording, said so)."""
    import sys

    from s2l_slam.config import from_dict
    from s2l_slam.sim.scenario import SimConfig
    from s2l_slam.sim.sonar import SonarConfig

    recorded = training.get("sonar") or {}
    if not recorded:
        print(f"eval-net: {model_path} records no simulated sonar (trained on a recording?): scored with the "
              "default one", file=sys.stderr)
        return SimConfig().sonar
    return from_dict(SonarConfig, recorded, source=f"{model_path}: its training record's sonar")
