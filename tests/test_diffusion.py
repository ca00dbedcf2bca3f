"""GaussianDiffusion: schedule, forward process, posterior and samplers against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests._pins import U
from violin_lightning.models.diffusion import GaussianDiffusion, make_betas


@pytest.fixture(autouse=True)
def _one_thread():
    """One intra-op thread: on a loaded 2-core machine two contending threads run these small ops
    ~10-20x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def np_cosine_abar(T: int, s: float = 0.008) -> np.ndarray:
    f = lambda u: np.cos((u / T + s) / (1 + s) * np.pi / 2) ** 2  # noqa: E731
    return np.array([f(t + 1) / f(0) for t in range(T)])


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
def test_schedule_buffers(schedule):
    T = 1000
    d = GaussianDiffusion(T, schedule)
    b = make_betas(T, schedule)
    ab = np.cumprod(1 - b)
    assert set(dict(d.named_buffers())) >= {"betas", "alphas_cumprod", "posterior_variance"}
    np.testing.assert_allclose(d.alphas_cumprod.numpy(), ab, rtol=1e-5, atol=1e-9)
    assert np.all(np.diff(ab) < 0) and 0 < ab[-1] < 1e-3
    if schedule == "cosine":
        # Away from the 0.999 clip at the very end, alpha_bar follows the cosine law exactly.
        np.testing.assert_allclose(ab[:990], np_cosine_abar(T)[:990], rtol=1e-6)
    else:
        np.testing.assert_allclose(b[[0, -1]], [1e-4, 2e-2])
    # The schedule is saved in the state dict.
    assert "alphas_cumprod" in d.state_dict()


@pytest.mark.parametrize("s", [0.0, 0.05])
def test_cosine_offset_s(s):
    """``cosine_s`` is improved DDPM's offset s: alpha_bar follows the cosine law with that s (and not the
    default 0.008's), through make_betas and the module's buffers alike."""
    T = 200
    ab = GaussianDiffusion(T, "cosine", cosine_s=s).alphas_cumprod.double().numpy()
    ref = np_cosine_abar(T, s)
    np.testing.assert_allclose(ab[: T - 5], ref[: T - 5], rtol=1e-6)
    np.testing.assert_allclose(np.cumprod(1 - make_betas(T, "cosine", cosine_s=s))[: T - 5], ref[: T - 5], rtol=1e-12)
    # The first step's noise grows with s: beta_0 = 1 - cos²((1/T + s)/(1 + s)·π/2) / cos²(s/(1 + s)·π/2).
    assert not np.allclose(ab[:10], np_cosine_abar(T)[:10], rtol=1e-3)
    assert ab[0] == pytest.approx(ref[0], rel=1e-6) and (ab[0] < np_cosine_abar(T)[0]) == (s > 0.008)


def test_q_sample_statistics():
    torch.manual_seed(0)
    d = GaussianDiffusion(1000, "cosine")
    n = 200_000
    x0 = torch.full((n, 1), 1.5)
    for ti in (0, 250, 700, 999):
        t = torch.full((n,), ti, dtype=torch.long)
        xt = d.q_sample(x0, t)
        ab = float(np.cumprod(1 - make_betas(1000, "cosine"))[ti])
        mean, std = 1.5 * math.sqrt(ab), math.sqrt(1 - ab)
        se = std / math.sqrt(n)
        assert abs(xt.mean().item() - mean) < 5 * se + 1e-6
        assert abs(xt.std().item() - std) < 0.01 * std + 1e-5
    # Explicit noise is used as given.
    noise = torch.randn(4, 3, 2)
    x0 = torch.randn(4, 3, 2)
    t = torch.tensor([0, 10, 500, 999])
    ab = torch.tensor(np.cumprod(1 - make_betas(1000, "cosine"))[t.numpy()], dtype=torch.float32)
    ref = ab.sqrt()[:, None, None] * x0 + (1 - ab).sqrt()[:, None, None] * noise
    torch.testing.assert_close(d.q_sample(x0, t, noise), ref)


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
def test_posterior_matches_numpy_formula(schedule):
    T = 1000
    d = GaussianDiffusion(T, schedule)
    b = make_betas(T, schedule)
    a = 1 - b
    ab = np.cumprod(a)
    ab_prev = np.append(1.0, ab[:-1])
    rng = np.random.default_rng(0)
    t = np.array([0, 1, 37, 500, 998, 999])
    x0 = rng.standard_normal((len(t), 5))
    xt = rng.standard_normal((len(t), 5))
    # Closed form (Ho et al. 2020, eq. 7): mean = sqrt(abar_{t-1}) beta_t/(1-abar_t) x0
    #                                         + sqrt(alpha_t)(1-abar_{t-1})/(1-abar_t) xt
    c1 = (np.sqrt(ab_prev) * b / (1 - ab))[t][:, None]
    c2 = (np.sqrt(a) * (1 - ab_prev) / (1 - ab))[t][:, None]
    var = ((1 - ab_prev) / (1 - ab) * b)[t][:, None]
    mean, v, lv = d.q_posterior(
        torch.tensor(x0, dtype=torch.float32), torch.tensor(xt, dtype=torch.float32), torch.tensor(t)
    )
    np.testing.assert_allclose(mean.numpy(), c1 * x0 + c2 * xt, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(v.numpy(), np.broadcast_to(var, (len(t), 5)), rtol=1e-4, atol=1e-9)
    assert v.shape == xt.shape and lv.shape == xt.shape
    # Clipped log-variance: t=0 (variance 0) takes t=1's value.
    np.testing.assert_allclose(lv[1:].numpy(), np.log(np.broadcast_to(var[1:], (len(t) - 1, 5))), rtol=1e-4)
    np.testing.assert_allclose(lv[0].numpy(), np.log(var[1]).repeat(5), rtol=1e-4)
    # At t=0 the posterior mean is x0 itself.
    np.testing.assert_allclose(mean[0].numpy(), x0[0], rtol=1e-5, atol=1e-6)


def test_sample_timesteps_uniform_and_seeded():
    d = GaussianDiffusion(10)
    g = torch.Generator().manual_seed(3)
    t = d.sample_timesteps(50_000, "cpu", generator=g)
    assert t.dtype == torch.long and t.min() == 0 and t.max() == 9
    counts = torch.bincount(t, minlength=10).float() / 50_000
    assert (counts - 0.1).abs().max() < 0.01
    t2 = d.sample_timesteps(50_000, "cpu", generator=torch.Generator().manual_seed(3))
    assert torch.equal(t, t2)


def test_ddim_timesteps():
    d = GaussianDiffusion(1000)
    ts = d.ddim_timesteps(50)
    assert len(ts) == 50 and ts[0] == 999 and ts[-1] == 0 and all(a > b for a, b in zip(ts, ts[1:]))
    assert d.ddim_timesteps(1000) == list(range(999, -1, -1))
    with pytest.raises(ValueError):
        d.ddim_timesteps(0)


def test_oracle_model_recovers_x0_with_ddpm_and_ddim():
    """A model that knows x0 exactly gets it back with DDPM and DDIM alike (no clipping)."""
    d = GaussianDiffusion(200, "cosine")
    x0 = torch.randn(3, 7, 4) * 3.0 + 2.0  # outside [-1, 1] on purpose: nothing may clip it
    fn = lambda xt, t: x0  # noqa: E731
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    out_ddpm = d.ddpm_sample(fn, x0.shape, generator=g())
    torch.testing.assert_close(out_ddpm, x0)
    for steps, eta in ((200, 0.0), (50, 0.0), (10, 1.0), (1, 0.0)):
        torch.testing.assert_close(d.ddim_sample(fn, x0.shape, steps=steps, eta=eta, generator=g()), x0)


def _mixture_x0_predictor(d: GaussianDiffusion, mus, sds, pis):
    """Analytic E[x0 | x_t] for a 1-D Gaussian mixture x0 ~ sum_k pi_k N(mu_k, sd_k^2)."""
    mus, sds, pis = (torch.tensor(v, dtype=torch.float64) for v in (mus, sds, pis))

    def fn(xt: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        ab = d.alphas_cumprod.double()[t][:, None]
        x = xt.double()  # [B, 1]
        var_k = ab * sds**2 + (1 - ab)  # marginal variance of x_t under component k
        logw = torch.log(pis) - 0.5 * torch.log(var_k) - 0.5 * (x - ab.sqrt() * mus) ** 2 / var_k
        w = torch.softmax(logw, dim=-1)
        post_mean_k = mus + ab.sqrt() * sds**2 / var_k * (x - ab.sqrt() * mus)
        return (w * post_mean_k).sum(-1, keepdim=True).to(xt.dtype)

    return fn


def test_ddim_T_steps_eta1_matches_ddpm_in_distribution():
    """DDIM with T steps and eta=1 is DDPM: same sample distribution on a 1-D Gaussian mixture."""
    T, n = 250, 20_000
    d = GaussianDiffusion(T, "cosine")
    mus, sds, pis = [-2.0, 1.5], [0.3, 0.5], [0.3, 0.7]
    fn = _mixture_x0_predictor(d, mus, sds, pis)
    a = d.ddpm_sample(fn, (n, 1), generator=torch.Generator().manual_seed(0))[:, 0].double()
    b = d.ddim_sample(fn, (n, 1), steps=T, eta=1.0, generator=torch.Generator().manual_seed(1))[:, 0].double()
    true_mean = sum(p * m for p, m in zip(pis, mus))
    true_var = sum(p * (s**2 + m**2) for p, m, s in zip(pis, mus, sds)) - true_mean**2
    se_mean = math.sqrt(true_var / n)
    # The two samplers agree with each other ...
    assert abs(a.mean() - b.mean()) < 5 * se_mean
    assert abs(a.std() - b.std()) < 0.03
    assert abs((a > 0).double().mean() - (b > 0).double().mean()) < 0.02
    q = torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9], dtype=torch.float64)
    assert (torch.quantile(a, q) - torch.quantile(b, q)).abs().max() < 0.08
    # ... and with the data distribution (the x0-predictor is the exact posterior mean).
    assert abs(a.mean() - true_mean) < 5 * se_mean
    assert abs(a.std() - math.sqrt(true_var)) < 0.05
    assert abs((a > 0).double().mean() - pis[1]) < 0.02
    # Same seed, same noise order: DDIM(T, eta=1) reproduces DDPM path by path (up to float32
    # rounding, which a few paths near the boundary between the modes amplify).
    c = d.ddim_sample(fn, (n, 1), steps=T, eta=1.0, generator=torch.Generator().manual_seed(0))[:, 0].double()
    err = (a - c).abs()
    assert torch.quantile(err, 0.99) < 1e-4 and err.max() < 0.05


def test_ddim_eta0_is_the_deterministic_transport_map():
    """For Gaussian data N(mu, sd^2) and the exact x0-predictor, DDIM with eta=0 integrates the
    probability-flow ODE, whose exact solution maps x_T to mu + sd * x_T (abar_T is ~0)."""
    d = GaussianDiffusion(1000, "cosine")
    mu, sd = 0.5, 2.0
    fn = _mixture_x0_predictor(d, [mu], [sd], [1.0])
    x_T = torch.randn(5_000, 1, generator=torch.Generator().manual_seed(5))
    exact = mu + sd * x_T
    s1000 = d.ddim_sample(fn, x_T.shape, steps=1000, x_T=x_T)
    assert (s1000 - exact).abs().quantile(0.99) < 0.02 * sd
    s50 = d.ddim_sample(fn, x_T.shape, steps=50, x_T=x_T)
    assert torch.equal(s50, d.ddim_sample(fn, x_T.shape, steps=50, x_T=x_T.clone()))  # deterministic
    # 50 steps: a few per cent of discretisation error (DDIM slightly under-disperses).
    assert abs(s50.std().item() / exact.std().item() - 1) < 0.06
    assert abs(s50.mean().item() - exact.mean().item()) < 0.02


def test_constraint_imposed_on_x0_each_step():
    d = GaussianDiffusion(100)
    shape = (2, 6, 3)
    mask = torch.zeros(1, 6, 1, dtype=torch.bool)
    mask[:, :2] = True
    value = torch.full(shape, 4.0)
    seen = []

    def fn(xt, t):
        seen.append(xt[:, :2].mean().item())
        return torch.zeros_like(xt)  # the model alone would return 0 everywhere

    for sampler in ("ddpm", "ddim"):
        out = d.sample(
            fn,
            shape,
            sampler=sampler,
            steps=20,
            generator=torch.Generator().manual_seed(0),
            constraint=(mask, value),
        )
        torch.testing.assert_close(out[:, :2], value[:, :2])
        torch.testing.assert_close(out[:, 2:], torch.zeros(2, 4, 3))
    # The constrained entries of x_t were pulled toward sqrt(abar_t) * value along the way.
    assert seen[-2] > 3.0


def test_schedule_moves_with_module_and_generator_on_cpu():
    d = GaussianDiffusion(50).double()
    assert d.alphas_cumprod.dtype == torch.float64
    d = GaussianDiffusion(50)
    x = d.ddim_sample(lambda xt, t: xt * 0, (2, 3), steps=5, generator=torch.Generator().manual_seed(0))
    assert x.shape == (2, 3) and torch.isfinite(x).all()


# ---------------------------------------------------------------------------------- DDPM over all T steps


def _full_chain_ddpm(d: GaussianDiffusion, fn, shape, seed: int, constraint=None) -> torch.Tensor:
    """Ancestral sampling over all T steps, written out from the buffers and q_posterior (the sampler as
    it was before respacing): x_T and every step's noise from one CPU generator, in that order, no
    noise at t = 0, the constraint imposed on every prediction."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(shape, generator=g)
    for i in range(d.timesteps - 1, -1, -1):
        t = torch.full((shape[0],), i, dtype=torch.long)
        x0 = fn(x, t)
        if constraint is not None:
            x0 = torch.where(constraint[0], constraint[1], x0)
        mean, _, log_var = d.q_posterior(x0, x, t)
        x = mean + torch.exp(0.5 * log_var) * torch.randn(shape, generator=g) if i > 0 else mean
    return x


def _tanh_x0(xt: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return 0.8 * torch.tanh(xt) + 1e-3 * t.view(-1, 1, 1).to(xt.dtype) - 0.5


def test_ddpm_over_all_T_steps_is_the_full_chain_bit_for_bit():
    """DDPM with every timestep is the ancestral sampler over the whole chain, bit for bit, with and
    without a constraint; the pinned numbers are that sampler's output on this seed before DDPM
    could be respaced (a change to the chain or to its order of draws moves them)."""
    d = GaussianDiffusion(1000, "cosine")
    fn = _mixture_x0_predictor(d, [-2.0, 1.5], [0.3, 0.5], [0.3, 0.7])
    out = d.ddpm_sample(fn, (64, 1), generator=torch.Generator().manual_seed(11))
    assert torch.equal(out, _full_chain_ddpm(d, fn, (64, 1), 11))
    assert torch.equal(out, d.sample(fn, (64, 1), "ddpm", 1000, generator=torch.Generator().manual_seed(11)))
    # The pinned numbers hold on another CPU within float32's rounding over the chain's 1000 steps (each
    # step a few float32 operations): depth x u, u = 2^-24 (tests/_pins.py). The sampling routes above are
    # the same operations in the same order, so they agree bit for bit on any machine.
    rtol = d.timesteps * U
    assert out.double().sum().item() == pytest.approx(26.48038911819458, rel=rtol)
    assert out.double().abs().sum().item() == pytest.approx(107.51697635650635, rel=rtol)
    np.testing.assert_allclose(out[:6, 0].numpy(), [2.1048081, -1.9831415, 1.5456960, 2.2244496, 1.1758676, 1.3513339],
                               rtol=rtol)  # fmt: skip
    shape = (3, 5, 2)
    mask = torch.zeros(1, 5, 1, dtype=torch.bool)
    mask[:, :2] = True
    value = torch.full(shape, 1.25)
    out = d.ddpm_sample(_tanh_x0, shape, generator=torch.Generator().manual_seed(11), constraint=(mask, value))
    assert torch.equal(out, _full_chain_ddpm(d, _tanh_x0, shape, 11, (mask, value)))
    assert torch.equal(out[:, :2], value[:, :2])
    assert out.double().sum().item() == pytest.approx(-5.721627593040466, rel=rtol)
    assert out[2, 3, 0].item() == pytest.approx(-1.1521692276000977, rel=rtol)


# ---------------------------------------------------------------------------------- DDPM respaced


def _np_respaced(ab: np.ndarray, S: np.ndarray) -> dict[str, np.ndarray]:
    """The process seen at the timesteps ``S`` (ascending), in float64 from alpha_bar alone: betas by
    ``beta'_i = 1 - abar_{S_i} / abar_{S_{i-1}}`` (abar_{S_{-1}} = 1), and the posterior
    ``q(x_{S_{i-1}} | x_{S_i}, x0)`` by conditioning the Gaussians ``x_s = sqrt(abar_s) x0 + ...`` and
    ``x_t | x_s ~ N(sqrt(abar_t / abar_s) x_s, 1 - abar_t / abar_s)``."""
    a_t = ab[S]
    a_s = np.append(1.0, a_t[:-1])
    r = a_t / a_s  # the one-jump alpha
    var = (1 - a_s) * (1 - r) / (1 - a_t)
    return {
        "betas": 1 - r,
        "alphas_cumprod": a_t,
        "alphas_cumprod_prev": a_s,
        "posterior_mean_coef1": np.sqrt(a_s) * (1 - r) / (1 - a_t),
        "posterior_mean_coef2": np.sqrt(r) * (1 - a_s) / (1 - a_t),
        "posterior_variance": var,
        "posterior_log_variance_clipped": np.log(np.append(var[1], var[1:])) if len(S) > 1 else None,
    }


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
@pytest.mark.parametrize("steps", [1, 2, 7, 50, 250, 999, 1000])
def test_respaced_process_against_its_definition(schedule, steps):
    T = 1000
    d = GaussianDiffusion(T, schedule)
    ab = np.cumprod(1 - make_betas(T, schedule))
    S = np.array([T - 1]) if steps == 1 else np.round(np.linspace(0, T - 1, steps)).astype(int)
    sp = d.respace(steps)
    assert sp["timesteps"].tolist() == S.tolist() and sp["timesteps"].dtype == torch.long
    assert len(S) == steps == d.evaluations("ddpm", steps)
    ref = _np_respaced(ab, S)
    for k, v in ref.items():
        if v is not None:
            assert sp[k].shape == (steps,) and sp[k].dtype == torch.float32, k
            np.testing.assert_allclose(sp[k].double().numpy(), v, rtol=2e-5, atol=1e-12, err_msg=k)
    # The respaced chain keeps the forward marginals: prod (1 - beta') = abar at S; the last step is exact.
    np.testing.assert_allclose(np.cumprod(1 - sp["betas"].double().numpy()), ab[S], rtol=1e-5, atol=1e-8)
    assert sp["posterior_mean_coef1"][0] == pytest.approx(1.0) and abs(sp["posterior_mean_coef2"][0]) < 1e-7
    if steps == T:  # the full chain is the buffers themselves
        assert all(torch.equal(sp[k], getattr(d, k)) for k in ref)
    # A step that jumps over timesteps adds more noise than the one at its end; one step apart, the same.
    jump = np.append(S[0] > 0, np.diff(S) > 1)
    assert (sp["betas"][jump] > d.betas[S[jump]]).all()
    torch.testing.assert_close(sp["betas"][~jump], d.betas[S[~jump]], rtol=1e-4, atol=0)


def test_respaced_ddpm_with_an_exact_model_returns_x0_and_calls_the_original_timesteps():
    """A model that knows x0 gets it back at any step count, constrained or not (no clipping); the
    network sees the original timesteps of the subsequence, descending, once each."""
    T = 200
    d = GaussianDiffusion(T, "cosine")
    x0 = torch.randn(3, 7, 4, generator=torch.Generator().manual_seed(2)) * 3.0 + 2.0
    seen: list[int] = []

    def fn(xt, t):
        assert (t == t[0]).all() and torch.isfinite(xt).all()
        seen.append(int(t[0]))
        return x0

    for steps in (1, 2, 10, 50, 199, 200):
        seen.clear()
        out = d.sample(fn, x0.shape, "ddpm", steps, generator=torch.Generator().manual_seed(1))
        torch.testing.assert_close(out, x0)
        assert seen == d.ddim_timesteps(steps) and len(seen) == d.evaluations("ddpm", steps) == steps
    mask = torch.zeros(1, 7, 1, dtype=torch.bool)
    mask[:, 4:] = True
    value = torch.full(x0.shape, -5.0)
    out = d.ddpm_sample(fn, x0.shape, steps=10, generator=torch.Generator().manual_seed(1), constraint=(mask, value))
    assert torch.equal(out[:, 4:], value[:, 4:])
    torch.testing.assert_close(out[:, :4], x0[:, :4])


def test_respaced_ddpm_constrained_entries_follow_the_forward_marginals_at_every_step():
    """Constrained everywhere to a value v, a respaced DDPM step draws x at S_{i-1} from the forward
    process's posterior given x0 = v: every x the network sees at S_i is then distributed as
    q(x_{S_i} | x0 = v) = N(sqrt(abar_{S_i}) v, 1 - abar_{S_i}) (x_T ~ N(0, 1), abar_{T-1} ~ 0). The old
    betas at the respaced timesteps would under-noise every step."""
    d = GaussianDiffusion(1000, "cosine")
    n, v = 20_000, 1.5
    ab = np.cumprod(1 - make_betas(1000, "cosine"))
    for steps in (5, 50):
        seen: dict[int, torch.Tensor] = {}

        def fn(xt, t, seen=seen):
            seen[int(t[0])] = xt.double()
            return torch.zeros_like(xt)

        out = d.sample(fn, (n, 1), "ddpm", steps, generator=torch.Generator().manual_seed(0),
                       constraint=(torch.ones(1, 1, dtype=torch.bool), torch.full((n, 1), v)))  # fmt: skip
        assert torch.equal(out, torch.full((n, 1), v)) and list(seen) == d.ddim_timesteps(steps)
        for t, x in seen.items():
            mean, var = math.sqrt(ab[t]) * v, 1 - ab[t]
            assert abs(x.mean().item() - mean) < 5 * math.sqrt(var / n), (steps, t)
            assert abs(x.var().item() / var - 1) < 5 * math.sqrt(2 / n), (steps, t)


def test_respaced_ddpm_samples_the_data_distribution():
    """DDPM-50 of 1000 with the exact x0-predictor of a 1-D Gaussian mixture draws that mixture (its
    mean, spread and mode weights); fewer steps drift away from it."""
    d = GaussianDiffusion(1000, "cosine")
    n = 20_000
    mus, sds, pis = [-2.0, 1.5], [0.3, 0.5], [0.3, 0.7]
    fn = _mixture_x0_predictor(d, mus, sds, pis)
    true_mean = sum(p * m for p, m in zip(pis, mus))
    true_sd = math.sqrt(sum(p * (s**2 + m**2) for p, m, s in zip(pis, mus, sds)) - true_mean**2)
    a = d.sample(fn, (n, 1), "ddpm", 50, generator=torch.Generator().manual_seed(0))[:, 0].double()
    assert abs(a.mean().item() - true_mean) < 5 * true_sd / math.sqrt(n)
    assert abs(a.std().item() - true_sd) < 0.05 and abs((a > 0).double().mean().item() - pis[1]) < 0.02
    # The two modes keep their own spread (sd 0.3 and 0.5), not blurred by too little noise per step.
    assert abs(a[a < 0].std().item() - 0.3) < 0.05 and abs(a[a > 0].std().item() - 0.5) < 0.05


def test_evaluations_count_the_respaced_steps():
    d = GaussianDiffusion(1000)
    for steps in (1, 7, 50, 250, 1000):
        assert d.evaluations("ddpm", steps) == d.evaluations("ddim", steps) == steps
    for bad in (0, 1001):
        with pytest.raises(ValueError, match="steps must be in 1..1000"):
            d.evaluations("ddpm", bad)
    with pytest.raises(ValueError, match="sampler must be one of"):
        d.evaluations("plms", 50)


@pytest.mark.parametrize("schedule,steps", [("cosine", 50), ("cosine", 7), ("linear", 20)])
def test_respaced_ddpm_is_ddim_at_eta_1_over_the_same_timesteps(schedule, steps):
    """DDIM's eta = 1 update is the respaced process's ancestral step (Song et al. 2021, eq. 16), and both
    samplers draw one noise tensor per step but the last: with the same generator they give one sample."""
    d = GaussianDiffusion(1000, schedule)
    shape = (3, 12, 2)
    ddpm = d.sample(_tanh_x0, shape, sampler="ddpm", steps=steps, generator=torch.Generator().manual_seed(5))
    ddim = d.sample(_tanh_x0, shape, sampler="ddim", steps=steps, eta=1.0, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(ddpm, ddim, rtol=1e-3, atol=5e-4)  # float32 rounding of two algebraic forms
    eta0 = d.sample(_tanh_x0, shape, sampler="ddim", steps=steps, eta=0.0, generator=torch.Generator().manual_seed(5))
    assert (eta0 - ddpm).abs().max() > 1e-2
