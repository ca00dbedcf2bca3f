"""Components: Normalizer, embeddings and the skip transformer (shapes, skips, conditioning)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from violin_lightning.models.components import (
    Normalizer,
    SkipBlock,
    SkipTransformer,
    TimestepEmbedding,
    sinusoidal_embedding,
    sinusoidal_positions,
)


@pytest.fixture(autouse=True)
def _one_thread():
    """One intra-op thread: on a loaded 2-core machine two contending threads run these small ops
    ~10-20x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# ---------------------------------------------------------------------------------- Normalizer


def test_normalizer_roundtrip_and_formula():
    rng = np.random.default_rng(0)
    mean = rng.standard_normal((77, 3)).astype(np.float32)
    std = rng.uniform(0.1, 2.0, (77, 3)).astype(np.float32)
    n = Normalizer((77, 3))
    assert not bool(n.initialized)
    n.set_stats(mean, std)
    assert bool(n.initialized)
    x = torch.randn(2, 5, 77, 3)
    y = n.normalize(x)
    np.testing.assert_allclose(y.numpy(), (x.numpy() - mean) / std, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(n.denormalize(y), x, rtol=1e-5, atol=1e-5)
    # float64 inputs are computed in float64
    assert n.normalize(x.double()).dtype == torch.float64


def test_normalizer_state_dict_and_checks():
    n = Normalizer(128)
    n.set_stats(torch.full((128,), 2.0), torch.zeros(128), eps=1e-3)  # constant channel: std floored
    assert torch.all(n.std == 1e-3)
    sd = n.state_dict()
    assert set(sd) == {"mean", "std", "initialized"}
    m = Normalizer(128)
    m.load_state_dict(sd)
    assert bool(m.initialized) and torch.equal(m.mean, n.mean)
    with pytest.raises(ValueError, match="shape"):
        n.set_stats(np.zeros(127), np.ones(127))
    with pytest.raises(ValueError, match="non-finite"):
        n.set_stats(np.full(128, np.nan), np.ones(128))
    with pytest.raises(ValueError, match="trailing shape"):
        n.normalize(torch.zeros(4, 64))
    with pytest.raises(RuntimeError, match="never set"):
        Normalizer(3).require_initialized()


# ---------------------------------------------------------------------------------- embeddings


def test_sinusoidal_embedding_formula():
    t = torch.tensor([0.0, 1.0, 17.0, 999.0])
    e = sinusoidal_embedding(t, 8)
    f = np.exp(-math.log(10000.0) * np.arange(4) / 4)
    ref = np.concatenate([np.cos(t.numpy()[:, None] * f), np.sin(t.numpy()[:, None] * f)], axis=1)
    np.testing.assert_allclose(e.numpy(), ref, rtol=1e-5, atol=1e-5)
    assert sinusoidal_embedding(t, 7).shape == (4, 7)
    assert torch.all(sinusoidal_embedding(t, 7)[:, -1] == 0)
    p = sinusoidal_positions(10, 8)
    ref3 = np.concatenate([np.cos(3.0 * f), np.sin(3.0 * f)])
    np.testing.assert_allclose(p[3].numpy(), ref3, rtol=1e-5, atol=1e-6)


def test_timestep_embedding_shape_and_distinct():
    emb = TimestepEmbedding(16, out_dim=24)
    out = emb(torch.tensor([0, 1, 500]))
    assert out.shape == (3, 24)
    assert not torch.allclose(out[0], out[1])


# ---------------------------------------------------------------------------------- skip transformer


def _randomise_ada(model: torch.nn.Module) -> None:
    """Give the zero-initialised adaLN layers random weights (as after some training)."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "ada" in name:
                p.normal_(0, 0.2)


@pytest.mark.parametrize("positions", ["sinusoidal", "learned", "none"])
@pytest.mark.parametrize("norm_first", [True, False])
def test_shapes(positions, norm_first):
    m = SkipTransformer(32, 4, 64, n_enc=3, n_dec=2, positions=positions, norm_first=norm_first, cond_dim=8)
    h = torch.randn(2, 11, 32)
    out = m(h, torch.randn(2, 8), torch.zeros(2, 11, dtype=torch.bool))
    assert out.shape == (2, 11, 32) and torch.isfinite(out).all()


def test_skip_sources_u_net_order_and_routing():
    m = SkipTransformer(16, 2, 32, n_enc=5, n_dec=4, dropout=0.0).eval()
    assert m.skip_sources == (3, 2, 1, 0)  # encoder 4 is the middle block
    enc_out, skip_in = {}, {}
    for i, blk in enumerate(m.encoder):
        blk.register_forward_hook(lambda mod, a, out, i=i: enc_out.__setitem__(i, out))
    for i, proj in enumerate(m.skip_proj):
        proj.register_forward_hook(lambda mod, a, out, i=i: skip_in.__setitem__(i, a[0]))
    m(torch.randn(2, 6, 16))
    for i, src in enumerate(m.skip_sources):
        torch.testing.assert_close(skip_in[i][..., 16:], enc_out[src])
    # n_enc == n_dec: no middle block, decoder 0 takes the last encoder output.
    assert SkipTransformer(16, 2, 32, n_enc=3, n_dec=3).skip_sources == (2, 1, 0)
    with pytest.raises(ValueError):
        SkipTransformer(16, 2, 32, n_enc=2, n_dec=3)


def test_long_skips_carry_signal():
    """Zeroing the skip half of the fusion linears changes the output: the skips are used."""
    torch.manual_seed(0)
    m = SkipTransformer(16, 2, 32, n_enc=3, n_dec=2, dropout=0.0).eval()
    h = torch.randn(2, 6, 16)
    base = m(h)
    with torch.no_grad():
        for proj in m.skip_proj:
            proj.weight[:, 16:] = 0
    assert (m(h) - base).abs().max() > 1e-3


def test_zero_init_adaln_blocks_are_identity():
    torch.manual_seed(0)
    blk = SkipBlock(32, 4, 64, dropout=0.0, cond_dim=8)
    h = torch.randn(3, 7, 32)
    torch.testing.assert_close(blk(h, torch.randn(3, 8)), h, rtol=0, atol=0)
    # Unconditioned blocks are not the identity (sanity check of the test itself).
    plain = SkipBlock(32, 4, 64, dropout=0.0)
    assert (plain(h) - h).abs().max() > 1e-3


def test_conditioning_changes_output():
    torch.manual_seed(0)
    m = SkipTransformer(32, 4, 64, n_enc=2, n_dec=1, dropout=0.0, cond_dim=8).eval()
    h = torch.randn(2, 5, 32)
    c1, c2 = torch.randn(2, 8), torch.randn(2, 8)
    # At init every adaLN layer is zero: the condition has no effect yet.
    torch.testing.assert_close(m(h, c1), m(h, c2))
    _randomise_ada(m)
    out1, out2 = m(h, c1), m(h, c2)
    assert (out1 - out2).abs().max() > 1e-2
    # Per-sequence: changing only sample 1's condition leaves sample 0 unchanged.
    c3 = c1.clone()
    c3[1] = c2[1]
    out3 = m(h, c3)
    torch.testing.assert_close(out3[0], out1[0])
    assert (out3[1] - out1[1]).abs().max() > 1e-2
    with pytest.raises(ValueError, match="cond"):
        m(h, None)


def test_key_padding_mask_isolates_padding():
    torch.manual_seed(0)
    m = SkipTransformer(16, 2, 32, n_enc=2, n_dec=2, dropout=0.0).eval()
    h = torch.randn(2, 8, 16)
    kpm = torch.zeros(2, 8, dtype=torch.bool)
    kpm[:, 5:] = True
    out = m(h, key_padding_mask=kpm)
    h2 = h.clone()
    h2[:, 5:] = torch.randn(2, 3, 16) * 10  # change only the padding
    out2 = m(h2, key_padding_mask=kpm)
    torch.testing.assert_close(out[:, :5], out2[:, :5])
    # Without the mask the change leaks into the valid tokens.
    assert (m(h) - m(h2))[:, :5].abs().max() > 1e-3
    # A fully padded sequence stays finite.
    full = torch.ones(2, 8, dtype=torch.bool)
    assert torch.isfinite(m(h, key_padding_mask=full)).all()


def test_positions():
    torch.manual_seed(0)
    h = torch.randn(1, 6, 16)
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    none = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0, positions="none").eval()
    # Without positions the trunk is permutation-equivariant ...
    torch.testing.assert_close(none(h[:, perm]), none(h)[:, perm], rtol=1e-5, atol=1e-5)
    sin = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0, positions="sinusoidal").eval()
    # ... with them it is not.
    assert (sin(h[:, perm]) - sin(h)[:, perm]).abs().max() > 1e-3
    learned = SkipTransformer(16, 2, 32, n_enc=1, n_dec=1, positions="learned", max_len=4)
    with pytest.raises(ValueError, match="max_len"):
        learned(h)
    with pytest.raises(ValueError, match="positions"):
        SkipTransformer(16, 2, 32, positions="rotary")


def test_every_parameter_gets_gradient():
    torch.manual_seed(0)
    m = SkipTransformer(16, 2, 32, n_enc=3, n_dec=2, dropout=0.0, cond_dim=4, positions="learned")
    _randomise_ada(m)
    m(torch.randn(2, 6, 16), torch.randn(2, 4)).pow(2).sum().backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not missing, missing


def test_attn_window_limits_the_receptive_field():
    """Band attention: with one block a token sees only tokens within ``w``; with ``n`` blocks within
    ``n·w``. A window covering the whole sequence is full attention."""
    torch.manual_seed(0)
    L, w = 24, 3
    one = SkipTransformer(16, 2, 32, n_enc=1, n_dec=0, dropout=0.0, attn_window=w).eval()
    h = torch.randn(1, L, 16)
    out = one(h)
    for j, inside in ((10 + w, True), (10 + w + 1, False), (10 - w - 1, False)):
        h2 = h.clone()
        h2[:, j] += 5.0 * torch.randn(16)
        change = float((one(h2) - out)[0, 10].abs().max())
        assert (change > 1e-4) if inside else (change < 1e-6), (j, change)
    three = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0, attn_window=w).eval()
    h2 = h.clone()
    h2[:, 10 + 3 * w + 1] += 5.0 * torch.randn(16)
    torch.testing.assert_close(three(h2)[0, 10], three(h)[0, 10])
    h2 = h.clone()
    h2[:, 10 + 3 * w] += 5.0 * torch.randn(16)  # not a constant: LayerNorm would remove it
    assert float((three(h2) - three(h))[0, 10].abs().max()) > 1e-5
    full = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0).eval()
    wide = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0, attn_window=L).eval()
    wide.load_state_dict(full.state_dict())
    torch.testing.assert_close(wide(h), full(h))
    # With padding: padded keys stay invisible, and a query whose band is all padding stays finite.
    kpm = torch.zeros(1, L, dtype=torch.bool)
    kpm[:, 12:] = True
    h2 = h.clone()
    h2[:, 12:] = 10 * torch.randn(L - 12, 16)
    torch.testing.assert_close(one(h, key_padding_mask=kpm)[:, :12], one(h2, key_padding_mask=kpm)[:, :12])
    assert torch.isfinite(one(h, key_padding_mask=kpm)).all()
    with pytest.raises(ValueError, match="attn_window"):
        SkipTransformer(16, 2, 32, attn_window=-1)


@pytest.mark.parametrize("w", [0, 2, 5, 40])
def test_banded_attention_is_the_masked_band(w):
    """``attention="banded"`` computes the band's scores only; against the band mask over the whole
    sequence (scaled_dot_product_attention, the reference) it gives the same outputs and gradients,
    with padding at the end, a padded run inside, a sequence that is all padding, and a window wider
    than the sequence. Tolerance: float32, a few roundings per score (sums of 16 products)."""
    torch.manual_seed(0)
    L = 30
    masked = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0, attn_window=w).eval()
    banded = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.0, attn_window=w, attention="banded").eval()
    banded.load_state_dict(masked.state_dict())
    kpm = torch.zeros(4, L, dtype=torch.bool)
    kpm[1, 20:] = True
    kpm[2, :] = True
    kpm[3, 8:12] = True
    for mask in (None, kpm):
        h = torch.randn(4, L, 16)
        h1, h2 = h.clone().requires_grad_(), h.clone().requires_grad_()
        a, b = masked(h1, key_padding_mask=mask), banded(h2, key_padding_mask=mask)
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
        g = torch.randn_like(a)
        (a * g).sum().backward()
        (b * g).sum().backward()
        torch.testing.assert_close(h2.grad, h1.grad, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="attn_window"):
        SkipTransformer(16, 2, 32, attention="banded")
    with pytest.raises(ValueError, match="attention"):
        SkipTransformer(16, 2, 32, attn_window=2, attention="sparse")


def test_byte_dropout_drops_at_its_quantised_rate_and_keeps_the_expectation():
    """``ByteDropout(0.1)`` zeroes each element with probability 26/256 (0.1 quantised to 1/256),
    independently of its byte's place in the random word, scales the rest by 256/230, is the
    identity in eval mode, reproducible under a seed, and has nn.Dropout's state dict (none)."""
    from violin_lightning.models.components.dropout import ByteDropout, byte_dropout, make_dropout

    n = 7 * 40_000
    x = torch.rand(n) + 0.5  # no zeros of its own
    torch.manual_seed(1)
    y = byte_dropout(x, 0.1)
    dropped = y == 0
    q = 26 / 256
    sigma = (q * (1 - q) / n) ** 0.5
    assert abs(float(dropped.float().mean()) - q) < 5 * sigma
    for place in range(7):  # each of the seven bytes of a word drops at the same rate
        assert abs(float(dropped.view(-1, 7)[:, place].float().mean()) - q) < 5 * sigma * 7**0.5
    # neighbours are independent: P(both dropped) = q^2
    both = float((dropped[1:] & dropped[:-1]).float().mean())
    assert abs(both - q * q) < 5 * (q * q / n) ** 0.5
    torch.testing.assert_close(y[~dropped], x[~dropped] * (256 / 230), rtol=0, atol=0)
    torch.manual_seed(1)
    assert torch.equal(byte_dropout(x, 0.1), y)
    m = ByteDropout(0.1).eval()
    assert m(x) is x
    assert byte_dropout(x, 0.0) is x
    g = x.clone().requires_grad_()
    torch.manual_seed(2)
    out = byte_dropout(g, 0.25)
    out.sum().backward()
    torch.testing.assert_close(g.grad, (out.detach() != 0).float() * (256 / 192), rtol=0, atol=0)
    # a rate below 1/512 quantises to 0: torch's dropout instead, at the rate asked
    torch.manual_seed(3)
    assert float((byte_dropout(x, 0.001) == 0).float().mean()) < 0.01
    with pytest.raises(ValueError, match="dropout kind"):
        make_dropout(0.1, "fast")
    a = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.1, attn_window=2)
    b = SkipTransformer(16, 2, 32, n_enc=2, n_dec=1, dropout=0.1, attn_window=2, attention="banded",
                        dropout_kind="bytes")
    assert list(a.state_dict()) == list(b.state_dict())
    b.load_state_dict(a.state_dict())
    h = torch.randn(2, 12, 16)
    torch.testing.assert_close(b.eval()(h), a.eval()(h), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="dropout_kind"):
        SkipTransformer(16, 2, 32, dropout_kind="fast")
