"""The per-step time budget: the planner's milliseconds per step for a ``(K, T)``, measured on this machine.

A timing is the median of a few planning calls (after two warm-up calls) from a real observation, with the
torch threads this process uses. Timings are cached per ``(K, T)``; since a plan costs more with more
samples and a longer horizon, a pair that dominates one over budget is over budget without being timed.
"""

from __future__ import annotations

import socket
import statistics
import time
from collections.abc import Callable, MutableMapping
from typing import Any

import torch


class BudgetError(ValueError):
    """No planner configuration of the search space meets the per-step time budget."""


def machine_key() -> str:
    """Where a timing holds: this host and its torch thread count (``"host/2threads"``)."""
    return f"{socket.gethostname()}/{torch.get_num_threads()}threads"


def time_call(call: Callable[[], Any], repeats: int = 5, warmup: int = 2) -> float:
    """The median wall-clock milliseconds of ``call()`` over ``repeats`` calls, after ``warmup`` untimed ones."""
    for _ in range(warmup):
        call()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


class PlanTimer:
    """Milliseconds per planning step of each ``(K, T)``, measured once and cached.

    Args:
        plan_call: ``(samples, horizon) -> call``, a callable making one planning step of that size.
        cache: ``"KxT" -> ms``, read and written (e.g. a study's user attributes).
        repeats: Timed calls per pair (the median counts).
        on_measure: Called with the cache after every new measurement (to persist it).
    """

    def __init__(
        self,
        plan_call: Callable[[int, int], Callable[[], Any]],
        cache: MutableMapping[str, float] | None = None,
        *,
        repeats: int = 5,
        on_measure: Callable[[MutableMapping[str, float]], None] | None = None,
    ) -> None:
        self.plan_call = plan_call
        self.cache: MutableMapping[str, float] = {} if cache is None else cache
        self.repeats = repeats
        self.on_measure = on_measure

    @staticmethod
    def key(samples: int, horizon: int) -> str:  # noqa: D102
        return f"{samples}x{horizon}"

    def ms(self, samples: int, horizon: int) -> float:
        """The measured ms per step of ``(K, T)`` (timed now if not cached)."""
        key = self.key(samples, horizon)
        if key not in self.cache:
            self.cache[key] = time_call(self.plan_call(samples, horizon), self.repeats)
            if self.on_measure is not None:
                self.on_measure(self.cache)
        return self.cache[key]

    def dominated_over(self, samples: int, horizon: int, budget_ms: float) -> float | None:
        """The timing of a cached pair with ``K' <= K``, ``T' <= T`` over budget, if any (no timing needed)."""
        for key, ms in self.cache.items():
            k, t = (int(v) for v in key.split("x"))
            if k <= samples and t <= horizon and ms > budget_ms:
                return ms
        return None

    def within(self, samples: int, horizon: int, budget_ms: float) -> tuple[bool, float]:
        """Whether ``(K, T)`` meets the budget, and its (or a cheaper pair's, if that is already over) ms per step."""
        over = None if self.key(samples, horizon) in self.cache else self.dominated_over(samples, horizon, budget_ms)
        if over is not None:
            return False, over
        ms = self.ms(samples, horizon)
        return ms <= budget_ms, ms


def check_budget(timer: PlanTimer, samples: tuple[int, ...], horizons: tuple[int, ...], budget_ms: float) -> float:
    """The cheapest pair's ms per step; raises if even it is over ``budget_ms``.

    Raises:
        BudgetError: saying what the cheapest pair takes here and what to change.
    """
    k, t = min(samples), min(horizons)
    ms = timer.ms(k, t)
    if ms > budget_ms:
        raise BudgetError(
            f"no planner configuration meets the per-step budget of {budget_ms:g} ms: the cheapest in the search space, "
            f"K={k} samples and horizon T={t}, takes {ms:.3g} ms per step on this machine ({machine_key()}). "
            f"Raise the budget (--budget-ms) to at least {ms:.3g}, offer fewer samples or a shorter horizon "
            "(--samples, --horizons), or plan faster (more torch threads --threads, precision='bf16')"
        )
    return ms
