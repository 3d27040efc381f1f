"""The pose-diffusion configuration: one frozen dataclass, and the named presets as data.

Everything the schedulers, the loss and the sampler do is decided here, so a run is reproduced from
its config (plus the seed of the ``torch.Generator`` passed in). The presets:

* ``paper``: the official code's behaviour, quirks included, bit for bit against the golden data:
  diffusers' default *linear* betas (the paper's text says cosine), DDIM with S=2 *leading* steps
  (timesteps 500 and 0, although sampling starts from N(0, I), i.e. from the t=999 marginal),
  x0 clipped to [-1, 1], the final rotation left as the raw 3x3 output (never projected onto
  SO(3)), the official non-squared noise loss, one hypothesis.
* ``paper_cosine``: as ``paper`` but with what the paper's text states instead of what its code does:
  the cosine schedule (Nichol & Dhariwal 2021, diffusers' ``squaredcos_cap_v2``) and the squared
  epsilon loss ``||eps - eps_theta||^2`` (DDPM, Ho et al. 2020, Eq. 14). Needs its own training.
* ``x0``: the embedded default of ``configs/compact.yaml``, chosen from the learning curves of
  ``benchmarks/learning.py``: the ``paper`` schedule and sampler (linear betas, DDIM [500, 0], x0
  clipping), but the network predicts x0 itself (``prediction_type='sample'``) and the rotation is
  projected onto SO(3). Not the paper's objective: the paper's needs far more training than a CPU
  gives (an epsilon error at t = 500 reaches x0 amplified 3.4 times).
* ``improved``: keeps the training schedule of ``paper`` (so it runs with the official-schedule
  weights) and fixes the sampling: *trailing* spacing (the first step is t=999, the noise level the
  initial N(0, I) sample actually has), the rotation projected onto SO(3), and 8 hypotheses per
  object aggregated (median translation and size, chordal rotation mean) with their spread.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from types import MappingProxyType
from typing import Literal

import torch

from monodiff9d.config_check import check_types, checked_int
from monodiff9d.model.pose import pose_scale

BetaSchedule = Literal["linear", "squaredcos_cap_v2"]
TimestepSpacing = Literal["leading", "trailing"]
LossKind = Literal["official", "squared"]
Reduction = Literal["mean", "median"]
PredictionType = Literal["epsilon", "sample", "v_prediction"]

BETA_SCHEDULES: tuple[str, ...] = ("linear", "squaredcos_cap_v2")
TIMESTEP_SPACINGS: tuple[str, ...] = ("leading", "trailing")
LOSS_KINDS: tuple[str, ...] = ("official", "squared")
REDUCTIONS: tuple[str, ...] = ("mean", "median")
PREDICTION_TYPES: tuple[str, ...] = ("epsilon", "sample", "v_prediction")


#: The most pose hypotheses K per object a sampler draws. All K are one batched network pass of B * K rows per
#: DDIM step, and a row costs the paper's denoiser about 0.1 MB and 50 ms of a 2-core CPU (measured; the compact
#: one 0.03 MB and 3 ms). A bound, rather than batching the rows, because time grows with K whatever the batching:
#: at 256 a crowded frame of 20 objects is 5120 rows, 0.5 GB and minutes on a CPU, where K = 200000 asks for
#: hundreds of GB or never ends. More would buy nothing: the aggregate's sampling error falls as 1 / sqrt(K),
#: 5.7 times below the 8 of the ``improved`` preset at 256, far under the spread of the hypotheses themselves.
MAX_HYPOTHESES: int = 256


def check_num_hypotheses(value: object, name: str = "num_hypotheses") -> int:
    """``value`` as the number K of pose hypotheses per object: an integer in [1, :data:`MAX_HYPOTHESES`].

    The one check of K: the config, the sampler, the pipeline and the command lines (``--hypotheses``) use it.

    Raises:
        ValueError: naming ``name``.
    """
    why = f"at most {MAX_HYPOTHESES}: all hypotheses of all objects are one batched network pass"
    return checked_int(name, value, 1, MAX_HYPOTHESES, why=why)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"DiffusionConfig.{name}: expected one of {list(choices)}, got {value!r}")


@dataclass(frozen=True)
class DiffusionConfig:
    """Schedules, sampler, post-processing and loss of the 15-d pose diffusion.

    One flat dataclass, because YAML configs and checkpoints store these fields flat; the fields come in
    four groups, in this order:

    1. **Noise schedule and diffused units** (training and sampling; ``make_train_scheduler`` and
       ``make_sampling_scheduler``): ``num_train_timesteps``, ``beta_schedule``, ``beta_start``, ``beta_end``,
       ``size_scale``, ``translation_scale``.
    2. **Network output and loss** (training; the output type also tells the DDIM step how to read the
       network): ``prediction_type``, ``loss``.
    3. **DDIM sampler** (inference; ``make_sampling_scheduler`` and :func:`~monodiff9d.diffusion.sampling.denoise`):
       ``sampling_steps``, ``timestep_spacing``, ``clip_sample``, ``clip_sample_range``, ``set_alpha_to_one``,
       ``eta``.
    4. **Post-processing** of the samples (inference; :func:`~monodiff9d.diffusion.sampling.sample_poses`):
       ``num_hypotheses``, ``aggregate_translation``, ``aggregate_size``, ``symmetric_aggregation``,
       ``project_rotation``.

    Attributes:
        num_train_timesteps: T of the forward process q(x_t | x_0); training draws t in [0, T).
        beta_schedule: ``'linear'`` (betas ``linspace(beta_start, beta_end, T)``, the official code)
            or ``'squaredcos_cap_v2'`` (the cosine alpha-bar of Nichol & Dhariwal, the paper's text;
            ``beta_start``/``beta_end`` are then unused).
        beta_start, beta_end: end points of the linear schedule.
        size_scale, translation_scale: metres per diffused unit of the size and of the centred translation.
            The forward process adds unit-variance noise, so in metres (1.0, the official code) a few
            centimetres of translation offset are buried under the noise at almost every t; dividing
            by about their spread (e.g. 0.1 m and 0.05 m) puts every part of x0 on the unit scale the
            noise schedule assumes. Training divides x0 by them, sampling multiplies the result back;
            x0 clipping acts in the diffused units.
        prediction_type: what the network outputs: ``'epsilon'`` (the noise; the paper and the official code),
            ``'sample'`` (x0 itself) or ``'v_prediction'`` (``v = sqrt(a_t) eps - sqrt(1 - a_t) x0``, Salimans &
            Ho 2022). The loss compares the network output with the matching target; diffusers' DDIM step
            converts each to x0 and eps. Not the paper's method for the last two: an option for experiments.
        loss: ``'official'`` (sum over size, translation, rotation of the batch mean of the non-squared L2
            norm of the noise error, rotation by column) or ``'squared'`` (batch mean of ``||eps - eps_theta||^2``
            over the 15 components, Ho et al. 2020 Eq. 14). See :func:`monodiff9d.diffusion.loss.noise_loss`.
        sampling_steps: S, the number of DDIM steps (network evaluations) at inference.
        timestep_spacing: ``'leading'`` (``arange(S) * (T // S)`` reversed: [500, 0] for S=2, the
            official choice) or ``'trailing'`` (``round(arange(T, 0, -T/S)) - 1``: [999, 499] for S=2).
        clip_sample: clip the predicted x0 of every DDIM step to ``[-clip_sample_range, clip_sample_range]``.
            In the diffused units that is metres for size and centred translation, and matrix entries for
            the rotation, so 1.0 only bounds objects larger than 1 m or farther than 1 m from their points.
        clip_sample_range: the clipping bound.
        set_alpha_to_one: the last DDIM step uses alpha-bar_prev = 1 (it returns the clipped x0 itself).
        eta: DDIM stochasticity (0 = deterministic DDIM, Song et al. 2021 Eq. 12; 1 = DDPM-like). Any
            noise it needs is drawn from the generator passed to the sampler.
        num_hypotheses: K samples per object at inference, drawn in one batched pass.
        aggregate_translation, aggregate_size: how the K translations / sizes are combined.
        symmetric_aggregation: average only the y axes of y-symmetric objects (bottle, bowl, can, mugs with
            a hidden handle), whose turn about y is undetermined. ``False`` treats every object as asymmetric.
        project_rotation: project the final rotation (and each hypothesis) onto SO(3) by SVD. ``False``
            returns the raw 3x3 matrix as the official code does (parity).
    """

    # --- 1. noise schedule and diffused units (training and sampling) -------------------------
    num_train_timesteps: int = 1000
    beta_schedule: BetaSchedule = "linear"
    beta_start: float = 1e-4
    beta_end: float = 0.02
    size_scale: float = 1.0
    translation_scale: float = 1.0
    # --- 2. network output and loss (training) -------------------------------------------------
    prediction_type: PredictionType = "epsilon"
    loss: LossKind = "official"
    # --- 3. DDIM sampler (inference) -----------------------------------------------------------
    sampling_steps: int = 2
    timestep_spacing: TimestepSpacing = "leading"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    set_alpha_to_one: bool = True
    eta: float = 0.0
    # --- 4. post-processing of the samples (inference) -----------------------------------------
    num_hypotheses: int = 1
    aggregate_translation: Reduction = "mean"
    aggregate_size: Reduction = "mean"
    symmetric_aggregation: bool = True
    project_rotation: bool = True

    def __post_init__(self) -> None:
        check_types(self, "diffusion.")  # every field against its annotation, the YAML key named
        _check_choice("beta_schedule", self.beta_schedule, BETA_SCHEDULES)
        _check_choice("timestep_spacing", self.timestep_spacing, TIMESTEP_SPACINGS)
        _check_choice("loss", self.loss, LOSS_KINDS)
        _check_choice("prediction_type", self.prediction_type, PREDICTION_TYPES)
        _check_choice("aggregate_translation", self.aggregate_translation, REDUCTIONS)
        _check_choice("aggregate_size", self.aggregate_size, REDUCTIONS)
        if self.num_train_timesteps < 1:
            raise ValueError(f"DiffusionConfig.num_train_timesteps must be >= 1, got {self.num_train_timesteps}")
        self.check_steps(self.sampling_steps, "DiffusionConfig.sampling_steps")
        check_num_hypotheses(self.num_hypotheses, "DiffusionConfig.num_hypotheses")
        if not 0.0 < self.beta_start < self.beta_end < 1.0:
            raise ValueError(
                f"DiffusionConfig: need 0 < beta_start < beta_end < 1, got {self.beta_start}, {self.beta_end}"
            )
        if self.clip_sample_range <= 0:
            raise ValueError(f"DiffusionConfig.clip_sample_range must be > 0, got {self.clip_sample_range}")
        if self.eta < 0:
            raise ValueError(f"DiffusionConfig.eta must be >= 0, got {self.eta}")
        if not (self.size_scale > 0 and self.translation_scale > 0):
            raise ValueError(
                "DiffusionConfig.size_scale / translation_scale must be > 0, got "
                f"{self.size_scale}, {self.translation_scale}"
            )

    def check_steps(self, value: object, name: str = "num_inference_steps") -> int:
        """``value`` as a number S of DDIM steps: an integer in [1, ``num_train_timesteps``].

        DDIM steps are distinct timesteps of the training schedule, so there are at most T of them (S = T is
        the full DDPM chain; diffusers refuses more). The one check of S: the config, the sampling scheduler,
        the pipeline and the command lines (``--steps``) use it.

        Raises:
            ValueError: naming ``name``.
        """
        why = f"at most the {self.num_train_timesteps} timesteps the diffusion was trained with"
        return checked_int(name, value, 1, self.num_train_timesteps, why=why)

    def pose_scale(self, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """(15,) metres (or matrix entries) per diffused unit of each pose component: ``x_metric = x * scale``."""
        return pose_scale(self.size_scale, self.translation_scale, device=device, dtype=dtype)

    def replace(self, **changes: object) -> DiffusionConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        """The fields as a plain dict (what configs and checkpoints store)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, object], source: str = "diffusion") -> DiffusionConfig:
        """From a plain dict: a stored :meth:`to_dict`, or ``{'preset': NAME, **overrides}`` as configs write it.

        Raises:
            ValueError: unknown keys (named, with ``source``) or invalid values.
        """
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known - {"preset"})
        if unknown:
            raise ValueError(f"{source}: unknown diffusion key(s) {unknown}; expected some of {sorted(known)}")
        try:
            return preset(str(d.pop("preset", "paper")), **d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from e


_PAPER = DiffusionConfig(
    beta_schedule="linear",
    timestep_spacing="leading",
    sampling_steps=2,
    clip_sample=True,
    project_rotation=False,
    loss="official",
    num_hypotheses=1,
)

PRESETS: Mapping[str, DiffusionConfig] = MappingProxyType(
    {
        "paper": _PAPER,
        "paper_cosine": _PAPER.replace(beta_schedule="squaredcos_cap_v2", loss="squared"),
        "improved": _PAPER.replace(
            timestep_spacing="trailing",
            project_rotation=True,
            num_hypotheses=8,
            aggregate_translation="median",
            aggregate_size="median",
        ),
        # The embedded default (configs/compact.yaml): what learnt best on the CPU budget of
        # benchmarks/learning.py (docs/benchmarks.md): the paper's schedule and sampler, but the
        # network predicts x0 itself; the rotation is projected onto SO(3).
        "x0": _PAPER.replace(prediction_type="sample", project_rotation=True),
    }
)


def preset(name: str, **overrides: object) -> DiffusionConfig:
    """A named preset (see the module docstring), optionally with some fields overridden.

    Raises:
        ValueError: an unknown preset name (as :meth:`monodiff9d.model.config.ModelConfig.preset`).
    """
    if name not in PRESETS:
        raise ValueError(f"unknown diffusion preset {name!r}; expected one of {sorted(PRESETS)}")
    base = PRESETS[name]
    return base.replace(**overrides) if overrides else base
