"""``MPPIConfig``: every planning hyperparameter, validated once on construction."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from residual_mppi_gym.nn.scope import AUTO, PRECISIONS, Precision

Objective = Literal["residual", "greedy", "guided", "full", "valued"]
ControlCost = Literal["quadratic", "abs", "none"]
Termination = Literal["ignore", "stop", "mask"]

OBJECTIVES: tuple[str, ...] = ("residual", "greedy", "guided", "full", "valued")
CONTROL_COSTS: tuple[str, ...] = ("quadratic", "abs", "none")
TERMINATIONS: tuple[str, ...] = ("ignore", "stop", "mask")
#: Objectives a terminal value ``κ·γ^T·V(x_T)`` can be added to (``valued`` has its own, ``full`` has no prior).
VALUE_OBJECTIVES: tuple[str, ...] = ("residual", "greedy", "guided")
#: ``do_no_harm=True``'s ``value_margin``: a sample may end at most 1% below the prior's own plan's value.
DO_NO_HARM_MARGIN = 0.01
_DTYPES = {"float32": torch.float32, "float64": torch.float64, "float16": torch.float16, "bfloat16": torch.bfloat16}
#: Dtypes the planner's own arithmetic refuses: its noise, actions, scores and update need a wide float.
_NARROW_DTYPES = (torch.float16, torch.bfloat16)


@dataclass(frozen=True)
class MPPIConfig:
    """Hyperparameters of one Residual-MPPI planner (the paper's planning tables).

    Example:
        >>> cfg = MPPIConfig(horizon=5, samples=5000, noise_std=0.07, temperature=5e-3, prior_weight=1e-2)
        >>> cfg.noise_std
        (0.07,)
        >>> MPPIConfig(samples=0)
        Traceback (most recent call last):
        ...
        ValueError: MPPIConfig.samples must be an integer >= 1, got 0

    Attributes:
        horizon: Planning horizon ``T`` (steps).
        samples: Number of sampled action sequences ``K`` (per observation).
        noise_std: Std ``σ`` of the Gaussian perturbations ``ε ~ N(0, Σ = diag(σ²))``, in
            the env's action units: one float for all dimensions or one per dimension. The
            paper's released code reads its "Noise std." column as the variance σ²; pass
            ``math.sqrt(value)`` to reproduce it.
        temperature: ``λ > 0`` of the softmax weights ``exp(S/λ)``.
        prior_weight: ``ω′ ≥ 0``, the weight of ``log π(u|x)`` in the residual objective.
        discount: ``γ`` applied to step rewards (``γ^t``).
        objective: ``"residual"`` (the paper's method: ``r_R + ω′ log π``), ``"greedy"``
            (``r_R`` only, prior nominal), ``"guided"`` (``ω r + r_R``, prior nominal),
            ``"full"`` (``ω r + r_R``, zero nominal, no prior) or ``"valued"`` (guided plus
            ``ω γ^T V(x_T)`` from the prior's critic).
        basic_weight: ``ω``, the weight of the basic reward in guided/full/valued.
        include_nominal: Keep the unperturbed nominal as sample 0 (the paper's stabiliser).
        top_ratio: If set, only the best ``ceil(top_ratio·K)`` samples get weight (the
            paper's GTS trick); ``None`` keeps all.
        control_cost: ``"none"`` (default) — the score is the rewards alone: with an add-on
            that is 0 everywhere the plan is the prior's action (up to sampling noise and the
            bounds), so all a customization changes comes from the add-on. ``"quadratic"`` —
            the paper's Algorithm 1, ``− λ Σ_t û_tᵀΣ⁻¹ε_t``: the exact importance-sampling
            correction towards ``exp(S/λ)·N(U; 0, Σ)``, i.e. an extra action cost
            ``(λ/2) uᵀΣ⁻¹u`` that pulls plans towards zero action (with a zero add-on it cost
            the shipped HalfCheetah prior 23% of its running reward; docs/quickstart.md); the
            task presets pin it, as the paper does. ``"abs"`` — the paper's released code,
            ``− λ Σ_t û_tᵀΣ⁻¹|ε_t|`` (pytorch_mppi's ``noise_abs_cost``).
        seed: Seed of the planner's own ``torch.Generator``; ``None`` draws one from the OS.
        device: Torch device for planning (``"cpu"``, ``"cuda"``, ...).
        dtype: Torch dtype of the planner's own arithmetic (noise, actions, rewards, ``log π``,
            scores, weights, update): ``torch.float32`` (default) or ``torch.float64``, or their
            names. ``bfloat16`` and ``float16`` are refused: for bfloat16 networks set ``precision``.
        precision: How the networks multiply (:mod:`residual_mppi_gym.nn.scope`):
            ``"fp32"`` (default: exact, the same plans as ever) or ``"bf16"``, bfloat16 matmuls
            in the dynamics model, the prior and its value (``MLPDynamics``,
            ``SplitStateDynamics``, ``SB3Prior``, ``TorchPrior``), everything else in ``dtype``.
            1.6–2.9× faster per plan at the paper's K on the development CPU (AMX-BF16), slower
            on CPUs without bfloat16 units; sample scores agree with fp32's to a Pearson
            correlation of 0.999 (docs/benchmarks.md, "bf16 fidelity"). ``"auto"``: ``"bf16"``
            where the device has bfloat16 matrix units, else ``"fp32"``, decided once when the
            planner is built (:func:`residual_mppi_gym.nn.scope.resolve_precision`; the choice is
            ``PlanInfo.precision``).
        compile: Run the package's MLP forwards on CPU through ``torch.compile``
            (:mod:`residual_mppi_gym.nn.compiled`): faster (the bf16 model forward ~0.65× the
            eager one here), but the first plan compiles for a few seconds (announced when the
            planner is built); if compilation fails, a warning and the eager forwards. Off by default.
        termination: What a predicted termination does to a sample (the planner's
            ``terminated(obs, action, next_obs) -> (N,) bool`` predicate, e.g. Hopper's healthy
            range; docs/do_no_harm.md): ``"ignore"`` (default, the paper's objective: the
            predicate is not called), ``"stop"`` (after the step that terminates, the sample
            earns no reward, ``log π`` or terminal value, as the episode would have ended, and
            ``termination_penalty`` is subtracted at that step) or ``"mask"`` (``"stop"``, and
            only the samples that survive longest keep weight: any sample that survives the
            horizon outranks every one that does not).
        termination_penalty: ``c ≥ 0`` subtracted as ``γ^t·c`` from a sample at the step
            ``t`` it terminates (``"stop"`` and ``"mask"``), in score units.
        value_weight: ``κ ≥ 0``: add ``κ·γ^T·V(x_T)`` from the prior's critic at the horizon's
            end to the residual, greedy or guided score (0 for a sample that terminated);
            docs/algorithm.md, "A terminal value on the residual objective", says what the sum
            estimates. ``objective="valued"`` has its own (``ω·γ^T·V``).
        uncertainty_penalty: ``β ≥ 0``: subtract ``β·Σ_t γ^t d_t`` from each sample, ``d_t``
            the model's disagreement at that step (a model with ``step_with_disagreement``,
            e.g. :class:`~residual_mppi_gym.dynamics.EnsembleDynamics`; other models have none).
        uncertainty_threshold: ``τ > 0`` or ``None``: a sample whose disagreement exceeds ``τ``
            at any step gets no weight, and where the nominal's own rollout exceeds ``τ`` the
            plan is the nominal itself (the prior's actions): the model is not trusted there.
        warm_start: Sample around the previous plan shifted by one step (its last step the
            nominal's) instead of around the nominal, with the importance weights corrected so the
            estimate still targets Algorithm 1's distribution (docs/algorithm.md, "Warm start and
            iterations"); the nominal stays sample 0. Off by default; ``reset()`` forgets the plan.
        iterations: ``I ≥ 1`` MPPI updates per plan, the ``K`` samples shared among them (``K/I``
            each): each samples around the previous update's estimate, weights toward the same
            target, and the last one's estimate is the plan. 1 (default): Algorithm 1 as it is.
        deadline_ms: A wall-clock budget for one plan (ms), or ``None`` (default: every sample is
            scored). Samples are scored in blocks of ``deadline_block``; before each block after the
            first, if the time so far plus the last block's time would pass the deadline, the plan
            weights the samples scored so far (the nominal is sample 0 of the first block); if the
            nominal's rollout alone used up the budget, the plan is the nominal (the prior's
            actions). ``PlanInfo.samples_used`` and ``deadline_met`` say what happened.
        deadline_block: Samples per scored block under ``deadline_ms`` (the latency can overrun
            the deadline by up to about one block's time).
        value_margin: ``δ ≥ 0`` or ``None``: a sample whose end state the prior's critic values
            below the nominal's (the prior's own plan) by more than ``δ·|V(x_T^nominal)|`` gets no
            weight: the add-on is served only where the prior's critic says its own goals lose at
            most a share ``δ`` (a terminated sample's value is 0). Needs a prior with a critic.
        value_floor: An absolute floor on the prior's critic at a sample's end, or ``None``: a
            sample ending below it gets no weight while the nominal ends above it; where the nominal
            ends below it, samples ending below the nominal's value get none (never worse than the
            prior's own plan). In the critic's units (e.g. a share of its values on the prior's own
            states). Needs a prior with a critic.
        do_no_harm: The do-no-harm mode in one option: ``termination="mask"`` (where the planner
            is given a ``terminated`` predicate; an env that never terminates needs none) and
            ``value_margin`` :data:`DO_NO_HARM_MARGIN` unless set; docs/do_no_harm.md says what it
            promises, measured.
    """

    horizon: int = 5
    samples: int = 1000
    noise_std: float | Sequence[float] = 0.1
    temperature: float = 1e-2
    prior_weight: float = 1e-2
    discount: float = 0.9
    objective: Objective = "residual"
    basic_weight: float = 1.0
    include_nominal: bool = True
    top_ratio: float | None = None
    control_cost: ControlCost = "none"
    seed: int | None = 0
    device: str = "cpu"
    dtype: torch.dtype | str = field(default=torch.float32)
    precision: Precision | Literal["auto"] = "fp32"
    compile: bool = False
    termination: Termination = "ignore"
    termination_penalty: float = 0.0
    value_weight: float = 0.0
    uncertainty_penalty: float = 0.0
    uncertainty_threshold: float | None = None
    value_margin: float | None = None
    value_floor: float | None = None
    do_no_harm: bool = False
    deadline_ms: float | None = None
    deadline_block: int = 1024
    warm_start: bool = False
    iterations: int = 1

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"MPPIConfig.{name} must be {expected}, got {getattr(self, name)!r}")

        for name in ("horizon", "samples", "deadline_block", "iterations"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or int(value) < 1:
                fail(name, "an integer >= 1")
            object.__setattr__(self, name, int(value))  # numpy integers (np.int64(16)) become plain ints
        std = (self.noise_std,) if isinstance(self.noise_std, numbers.Real) else tuple(np.ravel(self.noise_std).tolist())
        if not std or not all(isinstance(s, numbers.Real) and math.isfinite(s) and float(s) > 0 for s in std):
            fail("noise_std", "a positive float or a non-empty sequence of positive floats")
        object.__setattr__(self, "noise_std", tuple(float(s) for s in std))
        for name, expected in (
            ("temperature", "a finite float > 0"),
            ("prior_weight", "a finite float >= 0"),
            ("discount", "in (0, 1]"),
            ("basic_weight", "a finite float"),
            ("termination_penalty", "a finite float >= 0"),
            ("value_weight", "a finite float >= 0"),
            ("uncertainty_penalty", "a finite float >= 0"),
        ):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                fail(name, expected)
            object.__setattr__(self, name, float(value))
        if self.top_ratio is not None:
            if isinstance(self.top_ratio, (bool, np.bool_)) or not isinstance(self.top_ratio, numbers.Real):
                fail("top_ratio", "None or in (0, 1]")
            object.__setattr__(self, "top_ratio", float(self.top_ratio))
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            fail("temperature", "a finite float > 0")
        if not (math.isfinite(self.prior_weight) and self.prior_weight >= 0):
            fail("prior_weight", "a finite float >= 0")
        if not (0 < self.discount <= 1):
            fail("discount", "in (0, 1]")
        if not math.isfinite(self.basic_weight):
            fail("basic_weight", "a finite float")
        for name in ("termination_penalty", "value_weight", "uncertainty_penalty"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                fail(name, "a finite float >= 0")
        self._optional_float("uncertainty_threshold", lowest=">")
        self._optional_float("deadline_ms", lowest=">", unit=" (milliseconds)")
        if self.iterations > self.samples:
            fail("iterations", f"at most samples={self.samples} (each iteration scores samples/iterations)")
        for name in ("warm_start",):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                fail(name, "True or False")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if not isinstance(self.do_no_harm, (bool, np.bool_)):
            fail("do_no_harm", "True or False")
        object.__setattr__(self, "do_no_harm", bool(self.do_no_harm))
        if self.do_no_harm:
            if self.termination == "ignore":
                object.__setattr__(self, "termination", "mask")
            if self.value_margin is None:
                object.__setattr__(self, "value_margin", DO_NO_HARM_MARGIN)
        self._optional_float("value_margin", lowest=">=")
        self._optional_float("value_floor", lowest=None)
        if self.value_margin is not None or self.value_floor is not None:
            if self.objective not in VALUE_OBJECTIVES:
                raise ValueError(
                    f"MPPIConfig.value_margin (and do_no_harm) compare samples by the prior's critic, for objectives "
                    f"{VALUE_OBJECTIVES}; got objective={self.objective!r}"
                )
        if self.termination not in TERMINATIONS:
            fail("termination", f"one of {TERMINATIONS}")
        if self.value_weight and self.objective not in VALUE_OBJECTIVES:
            raise ValueError(
                f"MPPIConfig.value_weight={self.value_weight} adds the prior's critic to objectives {VALUE_OBJECTIVES}; "
                f"objective={self.objective!r} "
                + ("has its own terminal value (ω·γ^T·V)" if self.objective == "valued" else "has no prior")
            )
        if self.objective not in OBJECTIVES:
            fail("objective", f"one of {OBJECTIVES}")
        if self.control_cost not in CONTROL_COSTS:
            fail("control_cost", f"one of {CONTROL_COSTS}")
        if self.top_ratio is not None and not (0 < self.top_ratio <= 1):
            fail("top_ratio", "None or in (0, 1]")
        if self.seed is not None and (isinstance(self.seed, (bool, np.bool_)) or not isinstance(self.seed, numbers.Integral)):
            fail("seed", "an int or None")
        if self.seed is not None:
            object.__setattr__(self, "seed", int(self.seed))
        if isinstance(self.dtype, str):
            if self.dtype not in _DTYPES:
                fail("dtype", f"a torch floating dtype or one of {tuple(_DTYPES)}")
            object.__setattr__(self, "dtype", _DTYPES[self.dtype])
        if not (isinstance(self.dtype, torch.dtype) and self.dtype.is_floating_point):
            fail("dtype", "a torch floating dtype")
        if self.dtype in _NARROW_DTYPES:
            raise ValueError(
                f"MPPIConfig.dtype={self.dtype} is refused: dtype is the planner's own arithmetic (noise, actions, scores, "
                "weights, update), which needs float32 or float64. For bfloat16 network forwards keep dtype=torch.float32 "
                "and set MPPIConfig(precision='bf16')"
            )
        if not isinstance(self.precision, str) or self.precision not in (*PRECISIONS, AUTO):
            fail("precision", f"one of {(*PRECISIONS, AUTO)}")
        if not isinstance(self.compile, (bool, np.bool_)):
            fail("compile", "True or False")
        object.__setattr__(self, "compile", bool(self.compile))
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError):
            fail("device", "a torch device string such as 'cpu' or 'cuda'")

    def _optional_float(self, name: str, *, lowest: Literal[">", ">="] | None, unit: str = "") -> None:
        """Check the field ``name`` is ``None`` or a finite real (``> 0`` or ``>= 0`` as ``lowest`` says); make it a float."""
        value = getattr(self, name)
        if value is None:
            return
        bad = isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or not math.isfinite(value)
        if bad or (lowest == ">" and value <= 0) or (lowest == ">=" and value < 0):
            bound = "" if lowest is None else f" {lowest} 0"
            raise ValueError(f"MPPIConfig.{name} must be None or a finite float{bound}{unit}, got {value!r}")
        object.__setattr__(self, name, float(value))

    @property
    def top_k(self) -> int:
        """How many samples keep weight: ``ceil(top_ratio·K)`` or ``K``."""
        if self.top_ratio is None:
            return self.samples
        return max(1, math.ceil(self.top_ratio * self.samples))
