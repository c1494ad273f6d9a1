"""Training S2L-Net: seeded, resumable, on CPU by default, on a GPU when there is one, and
unchanged under torchrun (DistributedDataParallel: gloo on CPU, nccl on GPUs).

The forward and backward passes run in bfloat16 mixed precision (torch.autocast) where the
hardware computes bfloat16 natively (TrainConfig.precision "auto"; on this project's AMX CPU
about 1.6 times as fast as float32 per epoch, docs/MODEL_CARD.md), float32 elsewhere.

Validation uses whole held-out worlds (s2l_slam.net.data.split_worlds) after every epoch, and
fits the return threshold there; the best epoch by validation loss is written to the output
weights file, with the training record (the dataset, its training and validation worlds with
their hashes, configs, the fitted convert config, history) in its metadata. A checkpoint
(`<out>.ckpt`: tensors and plain data, loaded weights-only) is written after every epoch;
`resume=True` continues from it.

`init` fine-tunes an earlier model (its config and input normalisation) instead of starting
from random weights. Validation then holds out only worlds that model never trained on, and the
new record lists that model's worlds too, so eval-net refuses every world either run saw.

Under torchrun (or any launcher that sets MASTER_ADDR, MASTER_PORT, RANK, WORLD_SIZE,
LOCAL_RANK) the process group comes from the environment; see _init_process_group for how a
single-machine run keeps every socket on 127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import os
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm import tqdm

from s2l_slam.conventions import EnergyscapeAxes
from s2l_slam.evaluation.net_metrics import best_threshold, scan_metrics
from s2l_slam.net.convert import ConvertConfig, range_image_to_scan
from s2l_slam.net.data import (
    ShardDataset,
    ShardWindowSampler,
    energyscape_statistics,
    read_manifest,
    split_worlds,
)
from s2l_slam.net.loss import LossConfig, s2l_loss
from s2l_slam.net.model import MODEL_NAMES, ModelConfig, build_model, config_by_name
from s2l_slam.net.predict import PRECISIONS, resolved_precision
from s2l_slam.net.train_config import TrainConfig
from s2l_slam.net.weights import energyscape_mismatch, load_weights, save_weights


# The loss and scan rule that go with each model preset: the paper trains on one-hot targets
# and reads the argmax's probability alone; ours smooths the targets over neighbouring classes
# and reads the mass around the argmax (the config defaults).
PRESET_RULES = {
    "paper": (LossConfig(smoothing_sigma_bins=0.0), ConvertConfig(window_bins=0)),
    "improved": (LossConfig(), ConvertConfig()),
}


def checkpoint_path(out: Path) -> Path:
    return out.with_name(out.name + ".ckpt")


# What a resumed run may change: how long it goes on (the schedule then spans the new number of
# epochs) and where and how it computes; everything else defines the run it continues.
RESUMABLE_CHANGES = ("epochs", "threads", "device", "precision")


def _read_checkpoint(ckpt_file: Path) -> dict:
    if not ckpt_file.is_file():
        raise FileNotFoundError(f"{ckpt_file}: no checkpoint to resume from")
    try:
        return torch.load(ckpt_file, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError) as err:  # a run killed while it wrote one (before 77818af)
        raise ValueError(f"{ckpt_file}: not a readable checkpoint ({err}); start over with --force") from None


def resumed_config(out: str | Path, given: dict) -> TrainConfig:
    """The config to resume the run of `out` with: its checkpoint's, with the `given` fields
    (train() refuses those that would make it another run)."""
    ckpt_file = checkpoint_path(Path(out))
    stored = json.loads(_read_checkpoint(ckpt_file).get("train_config", "{}"))
    unknown = sorted(set(stored) - {f.name for f in dataclasses.fields(TrainConfig)})
    if unknown:
        raise ValueError(f"train: {ckpt_file} has settings this code does not know ({', '.join(unknown)}): a run of "
                         "other code; start over with --force")
    return dataclasses.replace(TrainConfig(**stored), **given)


def _cosine_schedule(total_steps: int):
    warmup = max(1, total_steps // 100)

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / total_steps))

    return factor


def _device(config: TrainConfig, local_rank: int) -> torch.device:
    if config.device not in ("auto", "cpu", "cuda"):
        raise ValueError(f"train config: device must be auto, cpu or cuda, got {config.device!r}")
    if config.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("train: --device cuda asked for, but torch sees no GPU")
    if config.device != "cpu" and torch.cuda.is_available():
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def _resolved_precision(precision: str, device: torch.device) -> str:
    """float32 or bfloat16 for a TrainConfig.precision on `device`: "auto" as for inference on
    a CPU (predict.resolved_precision), bfloat16 on a GPU that supports it."""
    if device.type == "cuda" and precision == "auto":
        return "bfloat16" if torch.cuda.is_bf16_supported() else "float32"
    return resolved_precision(precision)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _init_process_group(backend: str) -> None:
    """Join the process group described by the environment (torchrun's variables).

    torch's TCP rendezvous store listens on every interface, so when the master is this very
    machine (a loopback MASTER_ADDR) the rendezvous goes through a file instead and gloo is
    kept on the loopback interface: nothing then listens beyond 127.0.0.1."""
    if not _is_loopback(os.environ.get("MASTER_ADDR", "")):
        dist.init_process_group(backend)
        return
    os.environ.setdefault("GLOO_SOCKET_IFNAME", "lo")
    # one file per launch, so that a killed run's file cannot trip the next one: torchrun's run
    # id, else (its static rendezvous) the launcher's pid, which all its ranks share
    launch = os.environ.get("TORCHELASTIC_RUN_ID", "manual")
    if launch == "none":
        launch = f"pid{os.getppid()}"
    rendezvous = Path(tempfile.gettempdir()) / f"s2l-train-rendezvous-{os.environ['MASTER_PORT']}-{launch}"
    dist.init_process_group(backend, init_method=rendezvous.as_uri(),
                            rank=int(os.environ["RANK"]), world_size=int(os.environ["WORLD_SIZE"]))


def validate(model, loader, device, loss_config: LossConfig,
             convert: ConvertConfig) -> tuple[dict, ConvertConfig]:
    """Mean loss and scan metrics of `model` over `loader`, with the return threshold fitted
    on these samples (net_metrics.best_threshold); returns (metrics, the fitted convert)."""
    model.eval()
    losses, ranges, confidences, true = [], [], [], []
    every_column = dataclasses.replace(convert, threshold=0.0)
    with torch.no_grad():
        for energyscape, classes, true_ranges in loader:
            logits = model(energyscape.to(device).float())
            losses.append(s2l_loss(logits, classes.to(device), loss_config)[0].item())
            r, c = range_image_to_scan(logits.softmax(-1).cpu().numpy(), every_column)
            ranges.append(r)
            confidences.append(c)
            true.append(true_ranges.numpy())
    model.train()
    ranges, confidences, true = map(np.concatenate, (ranges, confidences, true))
    fitted = dataclasses.replace(convert, threshold=best_threshold(confidences, ranges, true))
    # +inf here for what the conversion may make NaN: the metrics count both as no return, and
    # the probabilities (with the no-return class) are not kept for the whole validation set
    metrics = scan_metrics(np.where(confidences >= fitted.threshold, ranges, np.inf), true)
    reported = ("within_5cm", "within_10cm", "mae_m", "detect_f1", "no_return_recall",
                "chamfer_m")
    return {"loss": float(np.mean(losses)), "threshold": fitted.threshold,
            **{k: metrics[k] for k in reported}}, fitted


def train_epoch(net, batches: tqdm, optimizer, schedule, device, loss_config: LossConfig,
                autocast_dtype: torch.dtype | None = None) -> float:
    """One pass of optimiser steps over `batches` (a progress bar over the loader, possibly
    disabled), the network's passes under autocast to `autocast_dtype` if given; returns the
    mean training loss."""
    net.train()
    losses = []
    for energyscape, classes, _ in batches:
        with torch.autocast(device.type, dtype=autocast_dtype) if autocast_dtype else nullcontext():
            logits = net(energyscape.to(device, non_blocking=True).float())
        loss, parts = s2l_loss(logits.float(), classes.to(device), loss_config)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
        batches.set_postfix(loss=f"{losses[-1]:.3f}", ce=f"{parts['ce']:.3f}")
    return float(np.mean(losses)) if losses else float("nan")


def _start_process(config: TrainConfig) -> tuple[torch.device, int, int]:
    """Device, rank and world size of this process (joining the process group under torchrun),
    with its thread count and seed set."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    device = _device(config, int(os.environ.get("LOCAL_RANK", "0")))
    if distributed:
        _init_process_group("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    processes_here = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    torch.set_num_threads(config.threads or max(1, len(os.sched_getaffinity(0)) // processes_here))
    torch.manual_seed(config.seed)
    return device, (dist.get_rank() if distributed else 0), (
        dist.get_world_size() if distributed else 1)


def train(
    data_dir: str | Path,
    out: str | Path,
    config: TrainConfig = TrainConfig(),
    loss_config: LossConfig | None = None,
    convert: ConvertConfig | None = None,
    resume: bool = False,
    init: str | Path | None = None,
    log=print,
    force: bool = False,
) -> dict:
    """Train on the dataset in data_dir, write the best weights to `out`; returns the record.
    The loss and convert configs default to those of the model preset (PRESET_RULES); `init`:
    weights to fine-tune (see the module's docstring). An `out` (or its checkpoint) that exists
    is refused unless `resume` continues its run or `force` replaces it."""
    if config.model not in MODEL_NAMES:
        raise ValueError(f"train: unknown model {config.model!r}; choose {', '.join(MODEL_NAMES)}")
    if config.precision not in PRECISIONS:
        raise ValueError(f"train: precision must be one of {', '.join(PRECISIONS)}, got {config.precision!r}")
    preset_loss, preset_convert = PRESET_RULES[config.model]
    loss_config, convert = loss_config or preset_loss, convert or preset_convert
    out = Path(out)
    device, rank, world_size = _start_process(config)
    precision = _resolved_precision(config.precision, device)
    autocast_dtype = torch.bfloat16 if precision == "bfloat16" else None
    distributed, lead = world_size > 1, rank == 0
    say = log if lead else (lambda *_: None)
    say(f"train: {torch.get_num_threads()} CPU threads per process, device {device}, "
        f"{world_size} process(es), {precision}")

    manifest = read_manifest(data_dir)
    if unfinished := sum(w is None for w in manifest.worlds):
        say(f"train: warning: {unfinished} of the {len(manifest.worlds)} worlds of {data_dir} are not written yet (an "
            "s2l dataset run that stopped: the same command completes it); training on the others")
    train_worlds, val_worlds = split_worlds(manifest, config.validation_fraction, config.seed)
    ckpt_file = checkpoint_path(out)
    if init and Path(init).resolve() == out.resolve():
        raise ValueError(f"train: --out {out} is the --init weights: training would overwrite what it starts from")
    if not resume and not force and (existing := [f for f in (out, ckpt_file) if f.exists()]):
        raise FileExistsError(f"train: {', '.join(map(str, existing))} exist(s): --resume to continue that run, "
                              "--force to start over and replace it, or another --out")
    checkpoint = None
    # what the run learns from: its worlds (seed and geometry) and their sonar
    run_data = json.loads(json.dumps({
        "worlds": sorted([int(w["seed"]), w["hash"]] for w in manifest.worlds
                         if w and int(w["seed"]) in train_worlds | val_worlds),
        "sonar": manifest.sonar, "energyscape": manifest.energyscape,
        "extra_noise_db": manifest.extra_noise_db}))
    if resume:
        checkpoint = _read_checkpoint(ckpt_file)
        preset = load_weights(out)[1].get("train_config", {}).get("model") if out.is_file() else None
        if preset not in (None, config.model):  # another preset's loss and scan rule on its weights
            raise ValueError(f"train: {out} is a run of the {preset!r} model: resume it with --model {preset}")
        _check_resumed_run(ckpt_file, checkpoint, config, run_data, data_dir, init)
    init_model, init_record = _load_init(init, config) if init and checkpoint is None else (None, {})
    # fine-tuning goes on from the same sonar: another sweep or gain is another input
    if init_record and (mismatch := energyscape_mismatch(init_record, EnergyscapeAxes.from_record(manifest.energyscape))):
        raise ValueError(f"train: the energyscapes of {data_dir} do not match those {init} was trained on: {mismatch}")
    if checkpoint is not None:  # a resumed fine-tuning keeps the worlds of the weights it started from
        init_record = json.loads(checkpoint.get("init", "{}"))
    init_trained = {int(w["seed"]) for w in init_record.get("training_worlds", [])}
    train_worlds, val_worlds = train_worlds | (val_worlds & init_trained), val_worlds - init_trained
    # the cache holds a whole sampler window: a smaller one decompresses a shard per sample
    train_set = ShardDataset(manifest, train_worlds, cache_shards=config.shard_window)
    val_set = ShardDataset(manifest, val_worlds, cache_shards=1) if val_worlds else None
    say(f"train: {len(train_set)} training samples from {len(train_worlds)} worlds, "
        f"{len(val_set) if val_set else 0} validation samples from {len(val_worlds)} worlds")

    if checkpoint is not None:
        model_config = ModelConfig.from_json(checkpoint["model_config"])
    elif init_model is not None:
        model_config = init_model.config
    else:
        offset, scale = energyscape_statistics(train_set, seed=config.seed)
        model_config = config_by_name(config.model, input_offset_db=offset, input_scale_db=scale)
    model = build_model(model_config)
    if init_model is not None:
        model.load_state_dict(init_model.state_dict())
    model = model.to(device)
    sampler = ShardWindowSampler(train_set, config.shard_window, config.seed, rank=rank,
                                 world_size=world_size)
    if len(sampler) == 0:  # every process takes as many samples as the one with the fewest shards
        shards = sum(1 for samples in sampler.by_shard if len(samples))
        raise ValueError(f"train: {shards} shard(s) of training samples for {world_size} process(es): each process "
                         "needs one; run fewer processes, or make the dataset with more shards")
    if distributed:
        say(f"train: each of the {world_size} processes takes {len(sampler)} of the training samples an epoch "
            "(whole shards, as many for each)")
    loader = DataLoader(train_set, batch_size=config.batch_size, sampler=sampler)
    # an upper bound: with several processes a rank's share of the shards varies by epoch
    steps_per_epoch = math.ceil(len(train_set) / (world_size * config.batch_size))
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr,
                                  weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, _cosine_schedule(config.epochs * steps_per_epoch))
    history, best, start_epoch, elapsed = [], None, 0, 0.0
    if checkpoint is not None:
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        schedule.load_state_dict(checkpoint["schedule"])
        history = json.loads(checkpoint["history"])
        best, start_epoch, elapsed = checkpoint["best"], checkpoint["epoch"], checkpoint["elapsed_s"]
        say(f"train: resumed from {ckpt_file} after epoch {start_epoch}")
    net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda"
                                  else None) if distributed else model
    val_loader = DataLoader(val_set, batch_size=config.batch_size) if val_set else None

    record = {
        "dataset": str(Path(data_dir).resolve()),
        "dataset_seed": manifest.seed,
        "energyscape": manifest.energyscape,  # the layout and scale the model expects
        "sonar": manifest.sonar,
        # (a dataset still being written lists its unfinished worlds as null)
        "training_worlds": _union(init_record.get("training_worlds", []),
                                  [w for w in manifest.worlds if w and int(w["seed"]) in train_worlds]),
        "validation_worlds": _union(init_record.get("validation_worlds", []),
                                    [w for w in manifest.worlds if w and int(w["seed"]) in val_worlds]),
        "train_config": dataclasses.asdict(config),
        "loss_config": dataclasses.asdict(loss_config),
        "processes": world_size,
        "device": device.type,
        "precision": precision,
        "threads": torch.get_num_threads(),
    }
    if init_record:
        record["init"] = {key: init_record.get(key) for key in (
            "weights", "dataset", "dataset_seed", "train_config", "loss_config", "epoch", "history", "init")}
    for epoch in range(start_epoch, config.epochs):
        started = time.perf_counter()
        sampler.set_epoch(epoch)
        progress = tqdm(loader, desc=f"epoch {epoch + 1}/{config.epochs}", disable=not lead,
                        leave=False)
        entry = {"epoch": epoch + 1, "train_loss": train_epoch(
            net, progress, optimizer, schedule, device, loss_config, autocast_dtype)}
        finite = torch.tensor([float(math.isfinite(entry["train_loss"]))], device=device)
        if distributed:  # every rank stops together, or none
            dist.all_reduce(finite, op=dist.ReduceOp.MIN)
        if not finite.item():
            raise ValueError(f"train: epoch {epoch + 1} ended with a non-finite training loss on a process "
                             f"(here {entry['train_loss']}): nothing saved from it; try a lower --lr")
        if lead:
            fitted = convert
            if val_loader is not None:
                metrics, fitted = validate(model, val_loader, device, loss_config, convert)
                entry.update({f"val_{k}": v for k, v in metrics.items()})
            elapsed += time.perf_counter() - started
            entry["elapsed_s"] = elapsed
            history.append(entry)
            score = entry.get("val_loss", entry["train_loss"])
            if best is None or score < best:
                best = score
                save_weights(out, model, {**record, "epoch": epoch + 1, "history": history,
                                          "convert_config": dataclasses.asdict(fitted)})
            partial = ckpt_file.with_name(ckpt_file.name + ".partial")  # a kill mid-write leaves the last one whole
            torch.save({
                "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                "schedule": schedule.state_dict(), "epoch": epoch + 1, "best": best,
                "elapsed_s": elapsed, "history": json.dumps(history),
                "model_config": model_config.to_json(), "init": json.dumps(init_record),
                "train_config": json.dumps(dataclasses.asdict(config)), "data": json.dumps(run_data),
            }, partial)
            os.replace(partial, ckpt_file)
            say("train: " + " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                     for k, v in entry.items()))
        if distributed:
            dist.barrier()
    if distributed:
        dist.destroy_process_group()
    # (the other processes' history is the checkpoint's, of a resumed run: the lead's alone is the run's)
    return {**record, "history": history if lead else [], "best_score": best, "weights": str(out)}


def _check_resumed_run(ckpt_file: Path, checkpoint: dict, config: TrainConfig, run_data: dict,
                       data_dir, init) -> None:
    """A resumed run goes on as it was started: the same settings (but RESUMABLE_CHANGES), the
    same worlds and sonar, the same weights it fine-tunes (checkpoints before session 32 record neither
    settings nor worlds)."""
    stored = json.loads(checkpoint.get("train_config", "{}"))
    changed = [f"--{name.replace('_', '-')} {getattr(config, name, None)} (it has {value})"
               for name, value in stored.items() if name not in RESUMABLE_CHANGES and getattr(config, name, None) != value]
    if changed:
        raise ValueError(f"train: {ckpt_file} is a run with other settings: {', '.join(changed)}; resume it "
                         "without them, or start another run (another --out, or --force)")
    recorded = json.loads(checkpoint.get("data", "null"))
    seeds = json.loads(checkpoint.get("worlds", "null"))  # (session 32's first checkpoints: the worlds' seeds alone)
    if (recorded is not None and recorded != run_data) or (
            seeds is not None and seeds != [seed for seed, _ in run_data["worlds"]]):
        raise ValueError(f"train: {data_dir} holds other worlds or another sonar's energyscapes than the run in "
                         f"{ckpt_file} started on (another dataset, or one finished since): resume it on its own, or "
                         "start another run")
    started_from = json.loads(checkpoint.get("init", "{}")).get("weights")
    if init and str(Path(init).resolve()) != started_from:
        raise ValueError(f"train: the run in {ckpt_file} fine-tunes {started_from or 'no weights'}, not {init}: "
                         "resume it without --init")


def _load_init(path: str | Path, config: TrainConfig):
    """The model to fine-tune and its training record; its preset must be config.model."""
    model, record = load_weights(path)
    preset = record.get("train_config", {}).get("model")
    if preset != config.model:
        raise ValueError(f"train: {path} is a {preset!r} model, not the {config.model!r} asked for "
                         "(--model must match the weights being fine-tuned)")
    return model, {**record, "weights": str(Path(path).resolve())}


def _union(*world_lists: list[dict]) -> list[dict]:
    """Worlds of all lists, each once (by hash), in order of appearance."""
    seen, out = set(), []
    for world in (w for worlds in world_lists for w in worlds):
        if world["hash"] not in seen:
            seen.add(world["hash"])
            out.append(world)
    return out
