"""S2L-Net weights as safetensors: tensors plus, in the file's string metadata, the model config
and the training record. Loading parses only JSON and raw tensors, never executes code from the
file; a missing, unreadable or incompatible file is one ValueError / FileNotFoundError naming it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from s2l_slam.conventions import EnergyscapeAxes
from s2l_slam.net.convert import ConvertConfig
from s2l_slam.net.model import ModelConfig, S2LNet, build_model

WEIGHTS_FORMAT = "s2l-net-1"
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "models" / "s2l_net.safetensors"
"""The model shipped with the package (docs/MODEL_CARD.md says how it was trained)."""


def convert_config_of(training: dict) -> ConvertConfig:
    """The range image -> scan rule a model was trained (and its threshold fitted) for."""
    return ConvertConfig(**training.get("convert_config", {}))


def energyscape_mismatch(training: dict, axes: EnergyscapeAxes) -> str | None:
    """Why `axes` are not the energyscapes a model was trained on (its record's layout and
    scale); None where they are, or where the record names none."""
    recorded = training.get("energyscape")
    return EnergyscapeAxes.from_record(recorded).mismatch(axes) if recorded else None


def seen_world_hashes(training: dict) -> set[str]:
    """Geometry hashes (s2l_slam.sim.world.world_hash) of every world a model was trained or
    validated on, from its training record."""
    worlds = training.get("training_worlds", []) + training.get("validation_worlds", [])
    # a bag recorded in a simulated world (s2l_slam.bag.to_dataset) names that world too
    return {w["hash"] for w in worlds} | {w["simulated_world"] for w in worlds if "simulated_world" in w}


def save_weights(path: str | Path, model: S2LNet, training: dict | None = None) -> None:
    """Write the model's parameters and buffers, its config and `training` (JSON-able)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    metadata = {
        "format": WEIGHTS_FORMAT,
        "model_config": model.config.to_json(),
        "training": json.dumps(training or {}),
    }
    partial = path.with_name(path.name + ".partial")  # a kill mid-write leaves the file before it whole
    save_file(state, str(partial), metadata=metadata)
    umask = os.umask(0)
    os.umask(umask)
    partial.chmod(0o666 & ~umask)  # safetensors writes its file for its owner alone; weights are to share
    os.replace(partial, path)


def load_weights(path: str | Path) -> tuple[S2LNet, dict]:
    """(model in eval mode, training record) from a file written by save_weights."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no S2L-Net weights file there")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise ValueError(f"{path}: not a safetensors S2L-Net weights file ({err})") from None
    if metadata.get("format") != WEIGHTS_FORMAT:
        raise ValueError(
            f"{path}: weights format {metadata.get('format')!r}, expected {WEIGHTS_FORMAT!r}"
        )
    try:
        config = ModelConfig.from_json(metadata["model_config"])
        with torch.device("meta"):  # the shapes its config claims, before a model is built to them
            expected = {name: tuple(t.shape) for name, t in build_model(config).state_dict().items()}
        found = {name: tuple(t.shape) for name, t in state.items()}
        if found != expected:
            wrong = sorted(set(found) ^ set(expected)) or [n for n in expected if found[n] != expected[n]]
            raise ValueError(f"its tensors do not fit its model config ({', '.join(wrong[:3])}"
                             f"{', ...' if len(wrong) > 3 else ''})")
        model = build_model(config)
        model.load_state_dict(state, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{path}: weights incompatible with this S2L-Net: {err}") from None
    try:
        training = json.loads(metadata.get("training", "{}"))
        _check_record(training)
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: its training record cannot be read here ({type(err).__name__}: {err}): "
                         "written by another version of S2L-SLAM?") from None
    return model.eval(), training


def _check_record(training) -> None:
    """Raise where the training record is not what the readers of it take (convert_config_of,
    the energyscape layout, seen_world_hashes)."""
    if not isinstance(training, dict):
        raise TypeError(f"a JSON {type(training).__name__}, not an object")
    convert_config_of(training)
    axes = EnergyscapeAxes.from_record(training.get("energyscape") or {})
    for name, default in vars(EnergyscapeAxes()).items():
        value, kind = getattr(axes, name), type(default)
        if isinstance(value, bool) or not isinstance(value, (int, float) if kind is float else kind):
            raise TypeError(f"energyscape.{name} is {value!r}, not a {kind.__name__}")
    seen_world_hashes(training)
