"""Process-wide torch settings for the training commands (the application layer calls these
instead of importing torch itself: torch is imported only under :mod:`metacal.training`)."""

from __future__ import annotations


def set_threads(n: int) -> None:
    """Use ``n`` intra-op CPU threads in torch (the benchmarks and ``metacal train`` use 1, so
    that runs are reproducible and share the machine fairly)."""
    import torch

    torch.set_num_threads(int(n))
