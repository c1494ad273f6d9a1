"""`s2l train --data DIR --out FILE`: train S2L-Net on a dataset from `s2l dataset`.

Options left out take the defaults of s2l_slam.net.train_config.TrainConfig (mirrored in
config/net.yaml), or with --resume the settings the run was started with. Runs unchanged under torchrun (one process per GPU or CPU share), e.g.
`torchrun --nproc-per-node 2 -m s2l_slam.cli train --data DIR --out FILE`.
"""

from __future__ import annotations

# option -> TrainConfig field
OPTIONS = {
    "model": str, "epochs": int, "batch_size": int, "lr": float, "threads": int, "seed": int,
    "validation_fraction": float, "device": str, "precision": str,
}


def register(sub) -> None:
    from s2l_slam.net.train_config import TrainConfig

    defaults = TrainConfig()
    p = sub.add_parser("train", help="train S2L-Net on a dataset (CPU by default, GPU if present)")
    p.add_argument("--data", required=True, metavar="DIR", help="dataset directory (manifest.json)")
    p.add_argument("--out", required=True, metavar="FILE", help="output weights (.safetensors)")
    choices = {"model": ("paper", "improved"), "device": ("auto", "cpu", "cuda"),
               "precision": ("auto", "float32", "bfloat16")}
    for field, kind in OPTIONS.items():
        p.add_argument("--" + field.replace("_", "-"), dest=field, type=kind,
                       choices=choices.get(field), help=f"default: {getattr(defaults, field)}"
                       + (" (the cores shared among the processes)" if field == "threads" else ""))
    p.add_argument("--resume", action="store_true", help="continue from FILE.ckpt")
    p.add_argument("--force", action="store_true", help="start over where FILE (or FILE.ckpt) exists, replacing it")
    p.add_argument("--init", metavar="WEIGHTS", help="fine-tune these weights (their model config "
                   "and normalisation) instead of starting from random ones")
    p.set_defaults(func=run, kept="the checkpoint of the last finished epoch is kept beside --out: the same "
                                   "command with --resume goes on from it")


def run(args) -> int:
    import dataclasses
    import json

    from pathlib import Path

    from s2l_slam.commands import check_outputs
    from s2l_slam.net.train import TrainConfig, checkpoint_path, resumed_config, train

    check_outputs([args.out, checkpoint_path(Path(args.out))])  # before the first epoch, not after it
    given = {f: getattr(args, f) for f in OPTIONS if getattr(args, f) is not None}
    # a resumed run keeps the settings it was started with; the options given must agree
    config = resumed_config(args.out, given) if args.resume else dataclasses.replace(TrainConfig(), **given)
    record = train(args.data, args.out, config, resume=args.resume, init=args.init, force=args.force)
    history = record["history"]
    if history:
        print(json.dumps(history[-1]))
        kept = next((e for e in history if e.get("val_loss", e["train_loss"]) == record["best_score"]), None)
        if kept is not None:
            by = "validation" if "val_loss" in kept else "training (no worlds held out)"
            print(f"train: {record['weights']} holds epoch {kept['epoch']} of {len(history)}, the lowest {by} loss "
                  f"({record['best_score']:.4g}); its checkpoint {checkpoint_path(Path(args.out))} goes on with --resume")
    return 0
