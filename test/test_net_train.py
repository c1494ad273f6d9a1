"""S2L-Net data loading, training (single process, resumed, two-process DDP) and evaluate()."""

import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch

from s2l_slam.cli import build_parser
from s2l_slam.net.data import ShardDataset, ShardWindowSampler, read_manifest, split_worlds
from s2l_slam.net.evaluate import evaluate
from s2l_slam.net.model import build_model, improved_config
from s2l_slam.net.synthetic import write_toy_dataset
from s2l_slam.net.train import TrainConfig, resumed_config, train
from s2l_slam.net.weights import convert_config_of, load_weights

TINY = TrainConfig(epochs=2, batch_size=8, lr=3e-3, threads=2, validation_fraction=0.25)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("toy"), worlds=4, samples_per_world=8,
                             shard_size=8, seed=3)


def test_manifest_problems_name_the_file(tmp_path, toy):
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        read_manifest(tmp_path)
    manifest = json.loads((toy / "manifest.json").read_text())
    manifest["energyscape"]["range_count"] = 250
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="manifest.json.*range_count"):
        read_manifest(tmp_path)
    manifest["energyscape"]["range_count"] = 500
    manifest["energyscape"]["azimuth_min"] = -1.047  # a sonar imaged over +-60 deg
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="manifest.json.*azimuth_min"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="manifest.json.*format"):
        read_manifest(tmp_path)


def test_dataset_samples_and_world_split(toy):
    manifest = read_manifest(toy)
    train_worlds, val_worlds = split_worlds(manifest, 0.25, seed=0)
    assert len(val_worlds) == 1 and not train_worlds & val_worlds
    assert train_worlds | val_worlds == {int(w["seed"]) for w in manifest.worlds}
    held_out = ShardDataset(manifest, val_worlds)
    assert len(held_out) == 8 and len(ShardDataset(manifest)) == 32
    energyscape, classes, ranges = held_out[0]
    assert energyscape.shape == (181, 500) and energyscape.dtype == torch.float16
    assert classes.shape == (181,) and classes.dtype == torch.int64
    finite = torch.isfinite(ranges)
    assert torch.equal(classes[~finite], torch.full_like(classes[~finite], -1))
    assert torch.equal(classes[finite], (ranges[finite] * 100).floor().long())


def test_split_covers_only_the_worlds_in_the_shards(tmp_path, toy):
    manifest = json.loads((toy / "manifest.json").read_text())
    manifest["worlds"].append(None)  # a dataset still being written: an unfinished world
    manifest["shards"] = manifest["shards"][:2]  # 16 samples, worlds 3000 and 3001
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    train_worlds, val_worlds = split_worlds(read_manifest(tmp_path), 0.5, seed=0)
    assert train_worlds | val_worlds == {3000, 3001} and len(val_worlds) == 1


def test_sampler_splits_shards_evenly_over_ranks(toy):
    dataset = ShardDataset(read_manifest(toy))
    ranks = [list(ShardWindowSampler(dataset, window=2, seed=1, rank=r, world_size=2))
             for r in range(2)]
    assert len(ranks[0]) == len(ranks[1]) == len(ShardWindowSampler(dataset, 2, 1, rank=1,
                                                                     world_size=2))
    assert not set(ranks[0]) & set(ranks[1])
    whole = list(ShardWindowSampler(dataset, window=2, seed=1))
    assert sorted(whole) == list(range(32))


def test_short_training_lowers_the_loss_and_resumes(tmp_path, toy):
    out = tmp_path / "net.safetensors"
    record = train(toy, out, TINY, log=lambda *_: None)
    losses = [e["train_loss"] for e in record["history"]]
    assert len(losses) == 2 and losses[-1] < losses[0]
    model, training = load_weights(out)
    best = min(record["history"], key=lambda e: e["val_loss"])  # the epoch that was kept
    assert training["epoch"] == best["epoch"]
    assert convert_config_of(training).threshold == best["val_threshold"]  # fitted there
    assert training["validation_worlds"] and training["training_worlds"]
    assert {w["seed"] for w in training["validation_worlds"]}.isdisjoint(
        w["seed"] for w in training["training_worlds"])
    resumed = train(toy, out, TrainConfig(**{**TINY.__dict__, "epochs": 3}), resume=True,
                    log=lambda *_: None)
    assert [e["train_loss"] for e in resumed["history"][:2]] == losses
    assert len(resumed["history"]) == 3
    # a second run onto the same weights (forgetting --resume) replaces nothing unless told to
    kept = out.read_bytes()
    with pytest.raises(FileExistsError, match="--resume to continue that run, --force to start over"):
        train(toy, out, TINY, log=lambda *_: None)
    with pytest.raises(ValueError, match="would overwrite what it starts from"):
        train(toy, out, TINY, init=out, force=True, log=lambda *_: None)
    assert out.read_bytes() == kept and not list(tmp_path.glob("*.partial"))
    with pytest.raises(ValueError, match="resume it with --model improved"):
        train(toy, out, TrainConfig(**{**TINY.__dict__, "model": "paper"}), resume=True, log=lambda *_: None)
    # a resumed run goes on as it was started: its settings, worlds and starting weights
    with pytest.raises(ValueError, match=r"is a run with other settings: --lr 0.01 \(it has "):
        train(toy, out, TrainConfig(**{**TINY.__dict__, "lr": 0.01}), resume=True, log=lambda *_: None)
    assert resumed_config(out, {"threads": 2}) == dataclasses.replace(TINY, epochs=3, threads=2)
    fewer = tmp_path / "fewer"
    shutil.copytree(toy, fewer)
    manifest = json.loads((fewer / "manifest.json").read_text())
    manifest["worlds"], manifest["shards"] = manifest["worlds"][:-1], manifest["shards"][:-1]
    (fewer / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="holds other worlds or another sonar.s energyscapes than the run in"):
        train(fewer, out, TINY, resume=True, log=lambda *_: None)
    ckpt = out.with_name(out.name + ".ckpt")
    state = torch.load(ckpt, weights_only=True)
    torch.save({**{k: v for k, v in state.items() if k != "data"}, "worlds": json.dumps([1, 2])}, ckpt)
    with pytest.raises(ValueError, match="holds other worlds"):  # a checkpoint that named the seeds alone
        train(toy, out, TINY, resume=True, log=lambda *_: None)
    torch.save(state, ckpt)
    with pytest.raises(ValueError, match="fine-tunes no weights, not .*: resume it without --init"):
        train(toy, out, TINY, resume=True, init=tmp_path / "other.safetensors", log=lambda *_: None)
    # a checkpoint cut short is one clear error
    ckpt = out.with_name(out.name + ".ckpt")
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        train(toy, out, TINY, resume=True, log=lambda *_: None)


def test_training_settings_that_cannot_work_are_refused_and_a_zero_fraction_holds_out_none(toy):
    for bad in ({"epochs": 0}, {"validation_fraction": 1.5}, {"batch_size": 0}, {"lr": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**{**TINY.__dict__, **bad})
    _, held_out = split_worlds(read_manifest(toy), 0.0, seed=0)
    assert held_out == set()


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_training_in_either_precision_lowers_the_loss_and_keeps_float32_weights(tmp_path, toy, precision):
    out = tmp_path / f"{precision}.safetensors"
    record = train(toy, out, TrainConfig(**{**TINY.__dict__, "precision": precision}), log=lambda *_: None)
    losses = [e["train_loss"] for e in record["history"]]
    assert losses[-1] < losses[0] and record["precision"] == precision
    model, training = load_weights(out)
    assert training["precision"] == precision
    assert all(p.dtype == torch.float32 for p in model.parameters())
    with pytest.raises(ValueError, match="precision must be one of auto, float32, bfloat16"):
        train(toy, out, TrainConfig(**{**TINY.__dict__, "precision": "float16"}), log=lambda *_: None)


def test_fine_tuning_starts_from_the_weights_and_keeps_their_worlds_out_of_validation(tmp_path, toy):
    first = tmp_path / "first.safetensors"
    train(toy, first, TINY, log=lambda *_: None)
    _, before = load_weights(first)
    seen = {w["seed"] for w in before["training_worlds"]}
    for seed in (0, 1):  # the first run's split, and one that holds out a world it trained on
        record = train(toy, tmp_path / f"tuned{seed}.safetensors",
                       TrainConfig(**{**TINY.__dict__, "epochs": 1, "seed": seed}),
                       init=first, log=lambda *_: None)
        assert seen <= {w["seed"] for w in record["training_worlds"]}
        assert not seen & {w["seed"] for w in record["validation_worlds"]}
        assert record["init"]["weights"] == str(first.resolve())
        assert record["init"]["history"] == before["history"]
        # it goes on from the first run's weights, not from scratch
        assert record["history"][0]["train_loss"] < before["history"][0]["train_loss"]
    resumed = train(toy, tmp_path / "tuned1.safetensors", TrainConfig(**{**TINY.__dict__, "seed": 1}),
                    resume=True, log=lambda *_: None)  # without init: the checkpoint remembers it
    assert seen <= {w["seed"] for w in resumed["training_worlds"]}
    assert resumed["init"]["weights"] == str(first.resolve()) and len(resumed["history"]) == 2
    with pytest.raises(ValueError, match="'improved' model, not the 'paper'"):
        train(toy, tmp_path / "paper.safetensors", TrainConfig(**{**TINY.__dict__, "model": "paper"}),
              init=first, log=lambda *_: None)


def _free_local_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_ddp_training_on_cpu(tmp_path, toy):
    out = tmp_path / "ddp.safetensors"
    env = {**os.environ, "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(_free_local_port()),
           "GLOO_SOCKET_IFNAME": "lo", "WORLD_SIZE": "2", "LOCAL_WORLD_SIZE": "2"}
    command = [sys.executable, "-m", "s2l_slam.cli", "train", "--data", str(toy), "--out",
               str(out), "--epochs", "1", "--batch-size", "4", "--model", "paper"]
    workers = [subprocess.Popen(command, env={**env, "RANK": str(r), "LOCAL_RANK": str(r)},
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
               for r in range(2)]
    logs = [w.communicate(timeout=120)[0] for w in workers]
    assert [w.returncode for w in workers] == [0, 0], logs
    assert "2 process(es)" in logs[0]
    model, training = load_weights(out)
    assert training["processes"] == 2
    assert training["threads"] == max(1, len(os.sched_getaffinity(0)) // 2)  # the cores shared between them
    assert "each of the 2 processes takes" in logs[0]
    # the paper's preset: its model, one-hot targets, the argmax's probability alone
    assert not model.config.skip_connections and not model.config.no_return_class
    assert training["loss_config"]["smoothing_sigma_bins"] == 0.0
    assert convert_config_of(training).window_bins == 0


def test_train_command_is_registered():
    args = build_parser().parse_args(["train", "--data", "D", "--out", "F", "--model", "paper"])
    assert args.model == "paper" and args.epochs is None


def test_evaluate_reports_net_baseline_and_latency(toy):
    shard = np.load(toy / read_manifest(toy).shards[0]["file"])
    torch.manual_seed(0)
    model = build_model(improved_config(input_offset_db=-50, input_scale_db=10))
    metrics = evaluate(model, shard["energyscape"], shard["ranges"], latency_repeats=5)
    for key in ("within_5cm", "within_10cm", "mae_m", "misses", "detect_f1", "detect_mcc",
                "no_return_recall", "return_fraction", "chamfer_m", "latency_ms_p50",
                "latency_ms_p99"):
        assert key in metrics
    for key in ("within_10cm", "detect_f1", "no_return_recall", "chamfer_m", "threshold_db"):
        assert f"baseline_{key}" in metrics
    assert metrics["baseline_return_fraction"] == metrics["return_fraction"]
    assert 0 < metrics["latency_ms_p50"] <= metrics["latency_ms_p99"]
    assert metrics["samples"] == 8
