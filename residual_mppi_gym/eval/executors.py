"""Where the harness's jobs run: in this process, one after another, or as Ray tasks.

An executor has ``slots`` (jobs it runs at once), ``put`` (share data with the workers),
``submit(fn, *args) -> handle`` and ``wait(handles) -> (handle, result, error)``: the scheduler
(:mod:`residual_mppi_gym.eval.scheduling`) keeps every slot busy through these alone.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import torch


class SerialExecutor:
    """Runs each job in this process when it is submitted (``workers=0``)."""

    slots = 1

    def __init__(self, threads: int) -> None:
        self.threads = threads
        self._done: dict[int, tuple[Any, BaseException | None]] = {}

    def put(self, data: Any) -> Any:
        """``data`` itself (a job here reads it directly)."""
        return data

    def submit(self, fn: Callable[..., Any], *args: Any) -> int:
        """Run ``fn(*args, threads=...)`` now (torch threads restored after); its handle."""
        previous = torch.get_num_threads()
        try:
            outcome: tuple[Any, BaseException | None] = (fn(*args, threads=self.threads), None)
        except Exception as exc:
            outcome = (None, exc)
        finally:
            torch.set_num_threads(previous)
        handle = len(self._done)
        self._done[handle] = outcome
        return handle

    def wait(self, handles: list[int]) -> tuple[int, Any, BaseException | None]:
        """``(handle, result, error)`` of the first of ``handles``."""
        handle = handles[0]
        return (handle, *self._done.pop(handle))

    def close(self) -> None:
        """Nothing to release."""


class RayExecutor:
    """Ray tasks of one CPU each, on a local Ray started here or an existing cluster."""

    def __init__(self, workers: int, address: str | None, object_store_mb: int = 200) -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is a dependency of the eval extra
            raise ImportError("--workers N needs Ray: pip install 'residual-mppi-gym[eval]' (or --workers 0)") from exc
        self.ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
            if address is None:
                kwargs.update(num_cpus=workers, object_store_memory=object_store_mb * 1024**2)
            ray.init(address=address, **kwargs)
        self.slots = workers if workers > 0 else max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote: dict[Callable[..., Any], Any] = {}

    def put(self, data: Any) -> Any:
        """``ray.put(data)``: one copy in the object store for every task."""
        return self.ray.put(data)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Start ``fn(*args, threads=1)`` as a Ray task of one CPU; its object ref."""
        if fn not in self._remote:
            self._remote[fn] = self.ray.remote(num_cpus=1)(fn)
        return self._remote[fn].remote(*args, threads=1)

    def wait(self, handles: list[Any]) -> tuple[Any, Any, BaseException | None]:
        """``(handle, result, error)`` of the first of ``handles`` to finish."""
        ready, _ = self.ray.wait(handles, num_returns=1)
        try:
            return ready[0], self.ray.get(ready[0]), None
        except Exception as exc:
            return ready[0], None, exc

    def close(self) -> None:
        """Shut Ray down if it was started here."""
        if self._owns:
            self.ray.shutdown()


def make_executor(workers: int, address: str | None, threads: int) -> SerialExecutor | RayExecutor:
    """In-process for ``workers=0`` without an address, else Ray."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    if workers == 0 and address is None:
        return SerialExecutor(threads)
    return RayExecutor(workers, address)
