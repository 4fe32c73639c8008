"""What a manifest records about the machine a model was made on."""

from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``'s ``model name`` on Linux, e.g. ``"AMD EPYC"``), else the platform's."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as info:
            for line in info:
                if line.lower().startswith("model name") and ":" in line:
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_description() -> str:
    """``"<n>-core <CPU model> (<arch>) CPU, <GPU or 'no GPU'>, torch <version>"``, for manifests and timings."""
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{os.cpu_count()}-core {cpu_model()} ({platform.machine()}) CPU, {gpu}, torch {torch.__version__}"
