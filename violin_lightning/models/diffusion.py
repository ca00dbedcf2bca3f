"""The Gaussian diffusion process: schedule, forward noising, x0-parameterised posterior, samplers.

This module knows nothing about data, networks or losses (the LightningModule owns those); it
holds the noise schedule in registered buffers, so the schedule moves with the device and is stored
with the model. Public API (stable)::

    make_betas(timesteps: int, schedule: str = "cosine", linear_start=1e-4, linear_end=2e-2,
               cosine_s=0.008) -> np.ndarray [T] float64
    GaussianDiffusion(timesteps=1000, schedule="cosine", linear_start=1e-4, linear_end=2e-2, cosine_s=0.008)
        .q_sample(x0, t, noise=None) -> xt
        .q_posterior(x0, xt, t) -> (mean, var, log_var)          # each shaped like xt
        .sample_timesteps(batch, device, generator=None) -> LongTensor [batch], uniform in [0, T)
        .ddim_timesteps(steps) -> list[int]                       # descending, T-1 ... 0 (both samplers')
        .respace(steps) -> dict[str, Tensor]                      # the process over those timesteps
        .evaluations(sampler, steps) -> int                       # network calls of one sample()
        .ddpm_sample(model_fn, shape, steps=None, generator=None, progress=False, constraint=None,
                     x_T=None) -> x0                               # steps None: all T
        .ddim_sample(model_fn, shape, steps=50, eta=0.0, generator=None, progress=False,
                     constraint=None, x_T=None) -> x0
        .sample(model_fn, shape, sampler="ddim", steps=50, eta=0.0, ...) -> x0   # dispatches

    model_fn(xt: Tensor [*shape], t: LongTensor [shape[0]]) -> x0_hat [*shape]

``t`` is always an index into the *original* T-step schedule (0 = least noise), also for DDIM and
DDPM with fewer steps, so one network serves every sampler. Conventions: ``alpha_bar_t = prod_{s<=t}
(1 - beta_s)``; ``x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) eps``.

**Steps.** Both samplers take ``steps`` in ``1..T``: the same subsequence ``S`` of the T timesteps
(:meth:`GaussianDiffusion.ddim_timesteps`) and one network evaluation per element. DDIM jumps between
them; DDPM runs ancestral sampling over the *respaced* process (improved DDPM, Nichol & Dhariwal
2021): the forward process seen only at ``S``, which is again a Markov chain, with
``alpha_bar'_i = alpha_bar_{S_i}`` and ``beta'_i = 1 - alpha_bar_{S_i} / alpha_bar_{S_{i-1}}``
(``alpha_bar_{S_{-1}} = 1``), its posterior coefficients and clipped log-variances computed from
those betas as for the full chain (:meth:`GaussianDiffusion.respace`). ``steps = T`` is the full chain.

**No clipping.** x0_hat is never clipped to [-1, 1] (an image default that damages motion).

**Constraints (inpainting).** ``constraint=(mask, value)`` with ``mask`` a bool tensor
broadcastable to ``shape`` and ``value`` broadcastable to ``shape``: at every step the network's
prediction is replaced by ``value`` where ``mask`` is True before the update, ``x0_hat <-
where(mask, value, x0_hat)``. With DDPM the constrained entries of ``x_s`` (``s`` the next timestep
of the respaced subsequence, ``t - 1`` over the full chain) are then drawn from ``q(x_s | x_t, x0 =
value)`` (the forward process's own posterior), so they follow the noised value the network saw in
training, the free entries are denoised in context, and the returned
sample equals ``value`` exactly on the mask. This is how long-form generation stitches overlapping
windows (EDGE): the overlap of the next window is constrained to the previous window's output.

**Randomness.** ``generator`` (a ``torch.Generator``, on any device, or one per sample) makes
sampling reproducible: noise is drawn on the generator's device and moved to the schedule's device,
so a CPU generator gives the same samples on CPU and GPU up to floating-point differences. With
one generator per sample, each sample's noise is its own stream: a sample does not depend on the
batch it was drawn in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

ModelFn = Callable[[Tensor, Tensor], Tensor]
Constraint = tuple[Tensor, Tensor]
SCHEDULES = ("cosine", "linear")
SAMPLERS = ("ddim", "ddpm")


def make_betas(
    timesteps: int,
    schedule: str = "cosine",
    linear_start: float = 1e-4,
    linear_end: float = 2e-2,
    cosine_s: float = 0.008,
) -> np.ndarray:
    """Noise schedule ``beta_t, t = 0..T-1`` (float64).

    * ``"linear"``: ``linspace(linear_start, linear_end, T)`` (DDPM; no rescaling by 1000/T).
    * ``"cosine"``: improved DDPM, ``alpha_bar(t) = cos(((t/T) + s) / (1 + s) * pi/2)^2`` and
      ``beta_t = min(1 - alpha_bar(t+1) / alpha_bar(t), 0.999)``.
    """
    if timesteps < 1:
        raise ValueError(f"timesteps must be >= 1, got {timesteps}")
    if schedule == "linear":
        return np.linspace(linear_start, linear_end, timesteps, dtype=np.float64)
    if schedule == "cosine":

        def abar(u: np.ndarray) -> np.ndarray:
            return np.cos((u / timesteps + cosine_s) / (1 + cosine_s) * math.pi / 2) ** 2

        t = np.arange(timesteps, dtype=np.float64)
        return np.minimum(1 - abar(t + 1) / abar(t), 0.999)
    raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")


Generators = torch.Generator | Sequence[torch.Generator] | None


def _randn(shape: tuple[int, ...], generator: Generators, device: torch.device, dtype) -> Tensor:
    """Standard normal noise ``shape``. ``generator``: None (the global RNG), one generator, or one per
    sample (``len == shape[0]``): sample ``b``'s noise then comes from its own stream, so it does not
    depend on which other samples share the batch."""
    if generator is None:
        return torch.randn(shape, device=device, dtype=dtype)
    if isinstance(generator, torch.Generator):
        return torch.randn(shape, generator=generator, device=generator.device, dtype=dtype).to(device)
    gens = list(generator)
    if len(gens) != shape[0]:
        raise ValueError(f"{len(gens)} generators for a batch of {shape[0]}")
    return torch.stack(
        [torch.randn(shape[1:], generator=g, device=g.device, dtype=dtype).to(device) for g in gens]
    )


def process_table(betas: np.ndarray) -> dict[str, np.ndarray]:
    """The quantities of the process with these ``betas [K]`` (float64, each ``[K]``): ``betas``,
    ``alphas_cumprod``, ``alphas_cumprod_prev`` (1 first), ``sqrt_alphas_cumprod``,
    ``sqrt_one_minus_alphas_cumprod``, ``posterior_variance``, ``posterior_log_variance_clipped`` (the
    first takes the second's value, as improved-diffusion; with ``K = 1`` it is ``log 0 = -inf``, never
    used: the last step adds no noise), ``posterior_mean_coef1`` (on x0), ``posterior_mean_coef2`` (on x_t)."""
    alphas = 1.0 - betas
    ab = np.cumprod(alphas)
    ab_prev = np.append(1.0, ab[:-1])
    post_var = betas * (1.0 - ab_prev) / (1.0 - ab)
    with np.errstate(divide="ignore"):
        post_logvar = np.log(np.append(post_var[1], post_var[1:])) if len(betas) > 1 else np.log(post_var)
    return {
        "betas": betas,
        "alphas_cumprod": ab,
        "alphas_cumprod_prev": ab_prev,
        "sqrt_alphas_cumprod": np.sqrt(ab),
        "sqrt_one_minus_alphas_cumprod": np.sqrt(1.0 - ab),
        "posterior_variance": post_var,
        "posterior_log_variance_clipped": post_logvar,
        "posterior_mean_coef1": betas * np.sqrt(ab_prev) / (1.0 - ab),
        "posterior_mean_coef2": (1.0 - ab_prev) * np.sqrt(alphas) / (1.0 - ab),
    }


def _apply(constraint: Constraint | None, x0_hat: Tensor) -> Tensor:
    if constraint is None:
        return x0_hat
    mask, value = constraint
    return torch.where(mask.to(device=x0_hat.device, dtype=torch.bool), value.to(x0_hat), x0_hat)


class GaussianDiffusion(nn.Module):
    """Discrete-time Gaussian diffusion with the schedule in buffers (float32, computed in float64).

    Buffers (all ``[T]``): ``betas``, ``alphas_cumprod``, ``alphas_cumprod_prev`` (1 at t=0),
    ``sqrt_alphas_cumprod``, ``sqrt_one_minus_alphas_cumprod``, ``posterior_variance``,
    ``posterior_log_variance_clipped`` (t=0 uses t=1's value, as improved-diffusion),
    ``posterior_mean_coef1`` (on x0), ``posterior_mean_coef2`` (on x_t).
    """

    def __init__(
        self,
        timesteps: int = 1000,
        schedule: str = "cosine",
        linear_start: float = 1e-4,
        linear_end: float = 2e-2,
        cosine_s: float = 0.008,
    ) -> None:
        super().__init__()
        self.timesteps = int(timesteps)
        self.schedule = schedule
        bufs = process_table(make_betas(timesteps, schedule, linear_start, linear_end, cosine_s))
        #: alpha_bar in float64, for :meth:`respace` (a plain array: not a buffer, not in the state dict).
        self._alphas_cumprod64 = bufs["alphas_cumprod"]
        for k, v in bufs.items():
            self.register_buffer(k, torch.tensor(v, dtype=torch.float32))

    # ------------------------------------------------------------------ helpers
    @property
    def device(self) -> torch.device:
        return self.betas.device

    @staticmethod
    def _extract(buf: Tensor, t: Tensor, like: Tensor) -> Tensor:
        """``buf[t]`` shaped ``[B, 1, ..., 1]`` to broadcast against ``like [B, ...]``."""
        out = buf.to(like.device)[t.to(like.device).long()].to(like.dtype)
        return out.view(-1, *([1] * (like.dim() - 1)))

    # ------------------------------------------------------------------ forward process
    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor | None = None) -> Tensor:
        """Draw ``x_t ~ q(x_t | x0) = N(sqrt(alpha_bar_t) x0, (1 - alpha_bar_t) I)``; ``t [B]``."""
        if noise is None:
            noise = torch.randn_like(x0)
        return (
            self._extract(self.sqrt_alphas_cumprod, t, x0) * x0
            + self._extract(self.sqrt_one_minus_alphas_cumprod, t, x0) * noise
        )

    def q_posterior(self, x0: Tensor, xt: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Mean, variance and (clipped) log-variance of ``q(x_{t-1} | x_t, x0)``, each shaped like ``xt``.

        ``mean = coef1_t x0 + coef2_t x_t``, ``coef1 = beta_t sqrt(abar_{t-1}) / (1 - abar_t)``,
        ``coef2 = (1 - abar_{t-1}) sqrt(alpha_t) / (1 - abar_t)``, ``var = beta_t (1 - abar_{t-1}) / (1 - abar_t)``.
        """
        return self._posterior(dict(self.named_buffers()), x0, xt, t)

    @classmethod
    def _posterior(
        cls, table: dict[str, Tensor], x0: Tensor, xt: Tensor, k: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`q_posterior` in the process ``table`` (the buffers, or :meth:`respace`'s) at its steps
        ``k [B]``."""
        mean = (
            cls._extract(table["posterior_mean_coef1"], k, xt) * x0
            + cls._extract(table["posterior_mean_coef2"], k, xt) * xt
        )
        var = cls._extract(table["posterior_variance"], k, xt).expand_as(xt)
        log_var = cls._extract(table["posterior_log_variance_clipped"], k, xt).expand_as(xt)
        return mean, var, log_var

    def sample_timesteps(
        self, batch: int, device: torch.device | str | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """Uniform timesteps ``[batch]`` in ``0 .. T-1`` (long), on ``device`` (default: the schedule's)."""
        device = torch.device(device) if device is not None else self.device
        if generator is None:
            return torch.randint(0, self.timesteps, (batch,), device=device)
        return torch.randint(0, self.timesteps, (batch,), generator=generator, device=generator.device).to(
            device
        )

    def ddim_timesteps(self, steps: int) -> list[int]:
        """``steps`` timesteps evenly spread over ``[0, T-1]``, descending, always including ``T-1`` and 0
        (one step: ``T-1`` alone); ``steps = T`` is every timestep. Both samplers use it (DDPM through
        :meth:`respace`). improved-diffusion's evenly spaced respacing (one section) picks the same
        timesteps for most counts and is at most one timestep away for the rest (rounding ties), except
        at one step, where it keeps t = 0, a single step from pure noise treated as nearly clean."""
        if not 1 <= steps <= self.timesteps:
            raise ValueError(f"steps must be in 1..{self.timesteps}, got {steps}")
        if steps == 1:
            return [self.timesteps - 1]
        ts = np.unique(np.round(np.linspace(0, self.timesteps - 1, steps)).astype(np.int64))
        return [int(t) for t in ts[::-1]]

    def respace(self, steps: int) -> dict[str, Tensor]:
        """The process over the ``K = steps`` timesteps ``S`` of :meth:`ddim_timesteps`, ascending: the
        buffers' quantities (:func:`process_table`) from ``beta'_i = 1 - abar_{S_i} / abar_{S_{i-1}}``
        (``abar_{S_{-1}} = 1``, float64), each ``[K]`` in the buffers' dtype and device, and
        ``"timesteps"``: ``S`` (long ``[K]``), the original timestep the network sees at step ``i``. With
        ``steps = T`` it is the buffers themselves (the full chain, bit for bit)."""
        ts = self.ddim_timesteps(steps)[::-1]
        if len(ts) == self.timesteps:
            table = dict(self.named_buffers())
        else:
            ab = self._alphas_cumprod64[ts]
            betas = 1.0 - ab / np.append(1.0, ab[:-1])
            like = {"dtype": self.betas.dtype, "device": self.device}
            table = {k: torch.tensor(v, **like) for k, v in process_table(betas).items()}
        return table | {"timesteps": torch.tensor(ts, dtype=torch.long, device=self.device)}

    def evaluations(self, sampler: str, steps: int) -> int:
        """Network evaluations of one call of :meth:`sample` (a progress bar's unit): ``steps`` respaced
        timesteps for either sampler."""
        if sampler in SAMPLERS:
            return len(self.ddim_timesteps(steps))
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")

    # ------------------------------------------------------------------ samplers
    def _init(self, shape, generator, x_T, dtype) -> Tensor:
        if x_T is not None:
            if tuple(x_T.shape) != tuple(shape):
                raise ValueError(f"x_T has shape {tuple(x_T.shape)}, expected {tuple(shape)}")
            return x_T.to(self.device, dtype)
        return _randn(tuple(shape), generator, self.device, dtype)

    @torch.no_grad()
    def ddpm_sample(
        self,
        model_fn: ModelFn,
        shape: tuple[int, ...],
        steps: int | None = None,
        generator: Generators = None,
        progress: bool = False,
        constraint: Constraint | None = None,
        x_T: Tensor | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> Tensor:
        """Ancestral sampling over the process respaced to ``steps`` timesteps (:meth:`respace`; None or
        T: the full chain): ``x_{S_{i-1}} ~ q(x_{S_{i-1}} | x_{S_i}, x0_hat)``, the network called at the
        original timestep ``S_i``; returns x0.

        At the last step the posterior mean is ``x0_hat`` itself (coef1 = 1, coef2 = 0) and no noise is
        added, so the result is the network's last prediction (with the constraint imposed).
        """
        table = self.respace(self.timesteps if steps is None else int(steps))
        ts = table["timesteps"].tolist()
        x = self._init(shape, generator, x_T, dtype)
        B = shape[0]
        for i in tqdm(range(len(ts) - 1, -1, -1), desc=f"DDPM-{len(ts)}", disable=not progress, leave=False):
            t = torch.full((B,), ts[i], device=self.device, dtype=torch.long)
            x0_hat = _apply(constraint, model_fn(x, t))
            k = torch.full((B,), i, device=self.device, dtype=torch.long)  # the step in the respaced process
            mean, _, log_var = self._posterior(table, x0_hat, x, k)
            if i > 0:
                x = mean + torch.exp(0.5 * log_var) * _randn(tuple(shape), generator, self.device, dtype)
            else:
                x = mean
        return x

    @torch.no_grad()
    def ddim_sample(
        self,
        model_fn: ModelFn,
        shape: tuple[int, ...],
        steps: int = 50,
        eta: float = 0.0,
        generator: Generators = None,
        progress: bool = False,
        constraint: Constraint | None = None,
        x_T: Tensor | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> Tensor:
        """DDIM over ``steps`` respaced timesteps (:meth:`ddim_timesteps`), x0-parameterised.

        With ``eps_hat = (x_t - sqrt(abar_t) x0_hat) / sqrt(1 - abar_t)``,
        ``sigma = eta sqrt((1 - abar_s)/(1 - abar_t)) sqrt(1 - abar_t/abar_s)`` and ``s`` the next
        (smaller) timestep (``abar_s = 1`` after the last), the update is
        ``x_s = sqrt(abar_s) x0_hat + sqrt(1 - abar_s - sigma^2) eps_hat + sigma z``.
        ``eta = 0`` is deterministic given x_T; ``steps = T, eta = 1`` is DDPM's ancestral sampler.
        """
        x = self._init(shape, generator, x_T, dtype)
        B = shape[0]
        ts = self.ddim_timesteps(steps)
        ab = self.alphas_cumprod
        for k in tqdm(range(len(ts)), desc=f"DDIM-{steps}", disable=not progress, leave=False):
            i = ts[k]
            t = torch.full((B,), i, device=self.device, dtype=torch.long)
            x0_hat = _apply(constraint, model_fn(x, t))
            a_t = ab[i].to(dtype)
            a_s = (
                ab[ts[k + 1]].to(dtype)
                if k + 1 < len(ts)
                else torch.ones((), device=self.device, dtype=dtype)
            )
            eps = (x - a_t.sqrt() * x0_hat) / (1 - a_t).sqrt()
            sigma = eta * ((1 - a_s) / (1 - a_t)).sqrt() * (1 - a_t / a_s).clamp_min(0).sqrt()
            x = a_s.sqrt() * x0_hat + (1 - a_s - sigma**2).clamp_min(0).sqrt() * eps
            if eta > 0 and k + 1 < len(ts):
                x = x + sigma * _randn(tuple(shape), generator, self.device, dtype)
        return x

    def sample(self, model_fn: ModelFn, shape: tuple[int, ...], sampler: str = "ddim", steps: int = 50,
               eta: float = 0.0, **kwargs) -> Tensor:  # fmt: skip
        """Dispatch to :meth:`ddim_sample` (``steps``, ``eta``) or :meth:`ddpm_sample` (``steps``
        respaced timesteps, ``steps = T`` the full chain; ``eta`` unused); ``kwargs``: their common
        arguments (generator, progress, constraint, x_T, dtype)."""
        if sampler == "ddim":
            return self.ddim_sample(model_fn, shape, steps, eta, **kwargs)
        if sampler == "ddpm":
            return self.ddpm_sample(model_fn, shape, steps, **kwargs)
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")

    def extra_repr(self) -> str:
        return f"timesteps={self.timesteps}, schedule={self.schedule!r}"
