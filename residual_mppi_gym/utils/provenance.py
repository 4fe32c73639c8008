"""What a manifest records about the machine a model was made on."""

from __future__ import annotations

import os
import platform


def machine_description() -> str:
    """``"<n>-core <arch> CPU, <GPU or 'no GPU'>, torch <version>"``, for manifests."""
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{os.cpu_count()}-core {platform.machine()} CPU, {gpu}, torch {torch.__version__}"
