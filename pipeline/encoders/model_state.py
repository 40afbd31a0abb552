"""One checkpoint layout for the trained pose models that carry a feature normaliser (PAE, FGD autoencoder)."""
from __future__ import annotations

from typing import Any

import numpy as np
import torch


def model_state(trained: Any) -> dict:
    """Config, weights, normaliser mean/std, loss history and metrics as a dict torch.load(weights_only=True) reads.

    `trained` has `config` (a ModelConfig), `model` (an nn.Module), `mean`, `std`, `history` and `metrics`."""
    return {
        "config": trained.config.to_dict(),
        "state_dict": {k: v.detach().clone() for k, v in trained.model.state_dict().items()},
        "mean": torch.from_numpy(np.asarray(trained.mean, dtype=np.float32).copy()),
        "std": torch.from_numpy(np.asarray(trained.std, dtype=np.float32).copy()),
        "history": [float(v) for v in trained.history],
        "metrics": {k: float(v) for k, v in trained.metrics.items()},
    }
