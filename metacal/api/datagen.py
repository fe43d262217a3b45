"""What a data-generation run (:mod:`metacal.sim.datagen`) needs before it starts."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from metacal.sim.datagen import DatagenConfig

BYTES_PER_SAMPLE = 1200   # runner log + dataset arrays + batch buffers, float64, per (B, T) sample


def estimated_bytes(cfg: DatagenConfig) -> float:
    """Memory a datagen run of config ``cfg`` needs, bytes: rollouts x samples of the longest
    rollout x :data:`BYTES_PER_SAMPLE` (measured peak RSS: ~0.8 kB per sample beyond a 60 MB
    base)."""
    return float(cfg.rollouts) * (max(cfg.duration) / cfg.dt + 1) * BYTES_PER_SAMPLE
