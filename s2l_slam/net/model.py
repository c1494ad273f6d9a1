"""S2L-Net: one sonar energyscape (azimuth x range, dB) -> a range image (azimuth x range classes).

The network is a convolutional stacked autoencoder, deeper and narrower (the paper's choice):
many 3x3 layers with few filters, downsampling by 2 in both axes per stage, so that far-apart
parts of the energyscape (a wall's echo seen in many beams, multipath) meet cheaply in the
bottleneck. To keep it fast on a CPU the range axis is folded into channels first
(space-to-depth by `range_fold`), so the first convolution already runs on a 4x shorter image;
the head unfolds it again, one logit per 1 cm class.

Output: logits (batch, AZIMUTH_COUNT, classes) with a softmax over the last axis per column;
classes = RANGE_CLASS_COUNT, plus one explicit "no return" class (index RANGE_CLASS_COUNT) when
`no_return_class` is set.

Two configurations: `paper_config()` (plain encoder-decoder, 500 classes, no return expressed
only through low confidence) and `improved_config()` (skip connections from every encoder level
and from the input, and the explicit no-return class). Label smoothing lives in the loss.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from s2l_slam.conventions import AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS, RANGE_CLASS_COUNT

MODEL_NAMES = ("paper", "improved")


@dataclass(frozen=True)
class ModelConfig:
    channels: tuple[int, ...] = (16, 24, 32, 48, 64, 96)
    """Filters per level: level 0 is the folded full-azimuth image, each further level halves
    both axes; six levels bring the whole 181 x 500 energyscape within one bottleneck cell's
    reach (the sonar's echoes spread over all azimuths, so the scan needs global context)."""
    convs_per_level: int = 2
    """3x3 convolutions per encoder level below level 0 (the first of them strided)."""
    range_fold: int = 4
    """Range bins folded into channels before the first convolution (must divide the bins)."""
    skip_connections: bool = True
    """Add each encoder level's features (and the folded input) into the decoder (U-Net style)."""
    no_return_class: bool = True
    """Predict an explicit "no return within range" class per column (index RANGE_CLASS_COUNT)."""
    input_offset_db: float = 0.0
    """Energyscape normalisation: the network sees (dB - input_offset_db) / input_scale_db.
    Set from the training data (see s2l_slam.net.data.energyscape_statistics)."""
    input_scale_db: float = 1.0
    """See input_offset_db."""

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @classmethod
    def from_json(cls, text: str) -> ModelConfig:
        fields = json.loads(text)
        return cls(**{**fields, "channels": tuple(fields["channels"])})

    @property
    def class_count(self) -> int:
        return RANGE_CLASS_COUNT + int(self.no_return_class)

    def validate(self) -> None:
        if ENERGYSCAPE_RANGE_BINS % self.range_fold or RANGE_CLASS_COUNT != ENERGYSCAPE_RANGE_BINS:
            raise ValueError(
                f"model config: range_fold {self.range_fold} must divide the "
                f"{ENERGYSCAPE_RANGE_BINS} range bins (one class per bin)"
            )
        if len(self.channels) < 2 or min(self.channels) < 1 or self.convs_per_level < 1:
            raise ValueError(f"model config: bad channels {self.channels} / convs_per_level")
        if not self.input_scale_db > 0:
            raise ValueError(f"model config: input_scale_db must be > 0, got {self.input_scale_db}")


def improved_config(**overrides) -> ModelConfig:
    """Our default: skip connections and an explicit no-return class."""
    return replace(ModelConfig(), **overrides)


def paper_config(**overrides) -> ModelConfig:
    """The paper's configuration: a plain stacked autoencoder with 500 range classes."""
    return replace(ModelConfig(skip_connections=False, no_return_class=False), **overrides)


def config_by_name(name: str, **overrides) -> ModelConfig:
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")
    return (paper_config if name == "paper" else improved_config)(**overrides)


def conv_block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class S2LNet(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        config.validate()
        self.config = config
        c, fold = config.channels, config.range_fold
        self.stem = conv_block(fold, c[0])
        self.encoder = nn.ModuleList(
            nn.Sequential(
                conv_block(c[i - 1], c[i], stride=2),
                *(conv_block(c[i], c[i]) for _ in range(config.convs_per_level - 1)),
            )
            for i in range(1, len(c))
        )
        # Decoder level i -> i-1: a 1x1 projection at the coarse size (cheap), upsample, then
        # (+ skip) a 3x3 convolution at the finer size.
        self.project = nn.ModuleList(nn.Conv2d(c[i], c[i - 1], 1) for i in range(1, len(c)))
        self.decoder = nn.ModuleList(conv_block(c[i - 1], c[i - 1]) for i in range(1, len(c)))
        head_in = c[0] + (fold if config.skip_connections else 0)
        # one 1x1 head: `fold` range logits per folded cell, plus (no_return_class) a channel
        # whose mean over range is the column's no-return logit
        self.head = nn.Conv2d(head_in, fold + int(config.no_return_class), 1)

    def forward(self, energyscape_db: torch.Tensor) -> torch.Tensor:
        """(batch, AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS) energyscapes in dB -> logits
        (batch, AZIMUTH_COUNT, class_count)."""
        cfg = self.config
        b, a, r = energyscape_db.shape
        if (a, r) != (AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS):
            raise ValueError(
                f"S2LNet expects energyscapes of shape (batch, {AZIMUTH_COUNT}, "
                f"{ENERGYSCAPE_RANGE_BINS}), got {tuple(energyscape_db.shape)}"
            )
        # normalised in the input's precision (float32: dB near the offset would lose their
        # fraction in bfloat16), then computed in the weights' precision
        x = ((energyscape_db - cfg.input_offset_db) / cfg.input_scale_db).to(self.head.weight.dtype)
        fold = cfg.range_fold
        # space-to-depth along range: channel k holds bins fold*j + k
        folded = x.reshape(b, a, r // fold, fold).permute(0, 3, 1, 2)
        levels = [self.stem(folded)]
        for stage in self.encoder:
            levels.append(stage(levels[-1]))
        h = levels[-1]
        for i in reversed(range(len(self.encoder))):
            finer = levels[i]
            h = F.interpolate(self.project[i](h), size=finer.shape[-2:], mode="nearest")
            if cfg.skip_connections:
                h = h + finer
            h = self.decoder[i](h)
        if cfg.skip_connections:
            h = torch.cat([h, folded], dim=1)
        out = self.head(h)
        # depth-to-space: (b, fold, a, r/fold) -> (b, a, r)
        logits = out[:, :fold].permute(0, 2, 3, 1).reshape(b, a, r)
        if cfg.no_return_class:
            no_return = out[:, fold].mean(dim=2, keepdim=True)  # (b, a, 1)
            logits = torch.cat([logits, no_return], dim=2)
        return logits


def fuse_for_inference(model: S2LNet) -> S2LNet:
    """A copy of `model` in eval mode with every batch norm folded into its convolution
    (the same function, about a tenth faster on a CPU)."""
    fused = copy.deepcopy(model).eval()
    for block in fused.modules():
        if isinstance(block, nn.Sequential) and isinstance(block[0], nn.Conv2d) and isinstance(
            block[1], nn.BatchNorm2d
        ):
            block[0] = fuse_conv_bn_eval(block[0], block[1])
            block[1] = nn.Identity()
    return fused


def build_model(config: ModelConfig) -> S2LNet:
    return S2LNet(config)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
