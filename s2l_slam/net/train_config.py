"""TrainConfig on its own, without torch: `s2l train --help` shows its defaults at once."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    model: str = "improved"
    """Model preset: "paper" or "improved" (s2l_slam.net.model)."""
    epochs: int = 30
    """Passes over the training worlds."""
    batch_size: int = 32
    """Samples per optimiser step and process."""
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up over the first 1% of the steps, then cosine
    decay to zero at the last step)."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    threads: int = 0
    """torch CPU threads per process (fixed and reported, so timings are comparable); 0: the
    machine's cores shared among its processes (LOCAL_WORLD_SIZE under torchrun), 2 on this
    project's 2-core machines with one process."""
    seed: int = 0
    """Seeds the model's initialisation, the world split and the sample order."""
    validation_fraction: float = 0.1
    """Fraction of the dataset's worlds held out for validation (at least one where there are
    two, unless 0: none)."""
    shard_window: int = 8
    """Shards shuffled together (more mixing, more memory: about 90 MB per 500-sample shard)."""
    device: str = "auto"
    """"auto" (a GPU when present), "cpu" or "cuda"."""
    precision: str = "auto"
    """Arithmetic of the forward and backward passes: "float32", "bfloat16" (mixed precision:
    torch.autocast, with the weights, the optimiser, the loss and validation in float32) or
    "auto": bfloat16 where the device computes it natively (a CPU with AVX512-BF16 or AMX, as
    for inference; a GPU that supports it), float32 elsewhere."""

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "shard_window"):
            if getattr(self, name) < 1:
                raise ValueError(f"train: {name} must be at least 1, got {getattr(self, name)}")
        if self.threads < 0:
            raise ValueError(f"train: threads must be at least 0 (0: the cores shared among the processes), got {self.threads}")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ValueError(f"train: validation_fraction must be at least 0 and under 1, got {self.validation_fraction}")
        if not self.lr > 0.0:
            raise ValueError(f"train: lr must be > 0, got {self.lr}")
