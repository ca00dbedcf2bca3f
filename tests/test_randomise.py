"""The randomiser (data/randomise.py): reproducible draws that cover their documented ranges, and
effects that do what they claim, measured by independent references (Schroeder's backward
integration for RT60, power ratios for SNR, spectra for filters and colours)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.signal as sps

from violin_lightning.data import randomise as rz
from violin_lightning.data.score import Note, Score

SR = 24000
EPS32 = float(np.finfo(np.float32).eps)


def _flat(d, prefix=""):
    """``{path: leaf}`` of a nested draw."""
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.update(_flat(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = d
    return out


def _same_draws(a: dict, b: dict) -> None:
    fa, fb = _flat(a), _flat(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        if isinstance(fa[k], float):
            assert fb[k] == pytest.approx(fa[k], rel=4 * np.finfo(float).eps, abs=0.0), k
        else:
            assert fa[k] == fb[k], k


def _score(seconds: float = 6.0) -> Score:
    notes, t, pitches = [], 0.1, [67, 69, 71, 72, 74, 76, 62, 64, 79, 81]
    for i, p in enumerate(pitches):
        d = seconds / len(pitches)
        notes.append(Note(p, t, t + 0.9 * d, 60 + 5 * i, slur=i // 2))
        t += d
    return Score(notes, "test")


def _power_db(x) -> float:
    x = np.asarray(x, np.float64)
    return 10 * math.log10(float(np.mean(x * x)))


# ------------------------------------------------------------------------------------------ draws


def test_draws_are_reproducible_and_json():
    for seed in (0, 1, 12345, rz.HELD_OUT_SEED + 7):
        a, b = rz.draw_conditions(seed), rz.draw_conditions(seed)
        _same_draws(a, b)
        _same_draws(a, json.loads(json.dumps(a)))  # JSON-serialisable, and the round trip is exact
    fa, fb = _flat(rz.draw_conditions(0)), _flat(rz.draw_conditions(1))
    differ = [k for k in fa if k in fb and isinstance(fa[k], float) and fa[k] != fb[k]]
    assert len(differ) > 30


def test_draws_cover_their_documented_ranges():
    n = 600
    draws = [rz.draw_conditions(s) for s in range(n)]
    R = rz.RANGES

    def check(values, lo, hi, name):
        v = np.asarray(values, np.float64)
        assert v.min() >= lo and v.max() <= hi, name
        span = hi - lo
        # uniform over n draws: the extreme draws come within 2 % of each end (miss probability < 1e-5)
        assert v.min() < lo + 0.02 * span and v.max() > hi - 0.02 * span, (name, v.min(), v.max())

    for k, (lo, hi) in R["instrument"].items():
        vals = [x for d in draws for x in np.ravel(d["instrument"][k])]
        check(vals, lo, hi, f"instrument.{k}")
    room = [d["room"] for d in draws]
    check([r["rt60_s"] for r in room], *R["room"]["rt60_s"], "rt60_s")
    check([r["predelay_s"] for r in room], *R["room"]["predelay_s"], "predelay_s")
    check([r["early_span_s"] for r in room], *R["room"]["early_span_s"], "early_span_s")
    check([r["drr_db"] for r in room if r["distance"] == "close"], *R["room"]["drr_close_db"], "drr close")
    check([r["drr_db"] for r in room if r["distance"] == "distant"], *R["room"]["drr_distant_db"], "drr distant")
    assert {r["n_early"] for r in room} == set(range(R["room"]["n_early"][0], R["room"]["n_early"][1] + 1))

    def share(flags, p, name):  # a Bernoulli(p) share within 4.5 standard deviations
        f = np.mean(flags)
        assert abs(f - p) < 4.5 * math.sqrt(p * (1 - p) / len(flags)), (name, f, p)

    share([r["distance"] == "close" for r in room], R["room"]["distance_p_close"], "close")
    ch = [d["chain"] for d in draws]
    check([c["eq_tilt_db_per_octave"] for c in ch], *R["chain"]["eq_tilt_db_per_octave"], "eq tilt")
    check([c["gain_db"] for c in ch], *R["chain"]["gain_db"], "gain")
    assert R["chain"]["gain_db"][1] - R["chain"]["gain_db"][0] >= 40.0
    check([c["compress_threshold_db"] for c in ch], *R["chain"]["compress_threshold_db"], "threshold")
    check([c["dc_offset"] for c in ch], *R["chain"]["dc_offset"], "dc")
    # log-uniform ones: covered within 3 % of each end in the log
    for key, rng_key in (("lowcut_hz", "lowcut_hz"), ("sample_rate_hz", "sample_rate_hz")):
        vals = np.log([c[key] for c in ch if c[key] is not None])
        lo, hi = np.log(R["chain"][rng_key])
        assert vals.min() >= lo - 1e-9 and vals.max() <= hi + 1e-9
        assert vals.min() < lo + 0.03 * (hi - lo) and vals.max() > hi - 0.03 * (hi - lo), key
    for key, p_key in (("highcut_hz", "p_highcut"), ("codec_lowpass_hz", "p_codec"), ("sample_rate_hz", "p_resample"),
                       ("clip_drive", "p_clip"), ("compress_ratio", "p_compress")):  # fmt: skip
        share([c[key] is not None for c in ch], R["chain"][p_key], key)
        if key != "sample_rate_hz":
            check([c[key] for c in ch if c[key] is not None], *R["chain"][key], key)
    noise = [d["noise"] for d in draws]
    share([x is not None for x in noise], R["noise"]["p_noise"], "noise")
    present = [x for x in noise if x is not None]
    assert {x["kind"] for x in present} == set(rz.NOISE_KINDS)
    check([x["snr_db"] for x in present], *R["noise"]["snr_db"], "noise snr")
    acc = [d["accompaniment"] for d in draws]
    share([x is not None for x in acc], R["accompaniment"]["p_accompaniment"], "accompaniment")
    present = [x for x in acc if x is not None]
    assert {x["timbre"] for x in present} == set(rz.TIMBRES)
    share([x["from_score"] for x in present], R["accompaniment"]["p_from_score"], "from score")
    check([x["snr_db"] for x in present], *R["accompaniment"]["snr_db"], "accompaniment snr")


def test_the_same_draws_give_the_same_audio_and_others_differ():
    sc = _score()
    d = rz.draw_conditions(3)
    a, b = rz.render_randomised(sc, SR, d), rz.render_randomised(sc, SR, json.loads(json.dumps(d)))
    assert a.dtype == np.float32 and a.shape == (int(round((sc.duration + 0.5) * SR)),)
    assert np.isfinite(a).all()
    tol = 8 * EPS32 * float(np.max(np.abs(a)))
    np.testing.assert_allclose(a, b, rtol=0, atol=tol)
    c = rz.render_randomised(sc, SR, rz.draw_conditions(4))
    assert np.max(np.abs(a - c)) > 1e3 * tol
    # notes [N, 4] play like the score they came from
    notes = np.array([[n.start, n.end, n.pitch, n.velocity] for n in sc.notes])
    np.testing.assert_allclose(rz.render_instrument(notes, SR, d["instrument"]),
                               rz.render_instrument(Score(list(sc.notes)), SR, d["instrument"]), rtol=0,
                               atol=1e-9)  # fmt: skip


# ------------------------------------------------------------------------------------------- room


def _schroeder_rt60(ir: np.ndarray, sr: int) -> float:
    """T30: the energy decay curve's slope from -5 to -35 dB, extrapolated to 60 dB."""
    e = np.cumsum(ir[::-1] ** 2)[::-1]
    db = 10 * np.log10(e / e[0])
    t = np.arange(len(db)) / sr
    sel = (db <= -5) & (db >= -35)
    return -60.0 / np.polyfit(t[sel], db[sel], 1)[0]


@pytest.mark.parametrize("rt60", [0.3, 1.0, 1.5, 2.5])
@pytest.mark.parametrize("distance", ["close", "distant", 3.0])
def test_room_ir_decays_in_the_asked_rt60_with_the_asked_direct_to_reverberant_ratio(rt60, distance):
    for seed in (0, 1):
        ir = rz.room_ir(SR, rt60, seed, distance)
        assert ir[0] == 1.0
        assert _schroeder_rt60(ir[1:], SR) == pytest.approx(rt60, rel=0.05)
        drr = 10 * math.log10(1.0 / float(np.sum(ir[1:] ** 2)))
        want = rz.DISTANCES[distance] if isinstance(distance, str) else distance
        assert drr == pytest.approx(want, abs=0.01)


def test_room_pre_delay_early_reflections_and_dry_room():
    ir = rz.room_ir(SR, 1.0, 0, "distant", predelay_s=0.02, n_early=8, early_span_s=0.03)
    first = np.flatnonzero(np.abs(ir[1:]) > 0)[0] + 1
    assert first == pytest.approx(0.02 * SR, abs=2)
    # the early reflections: within the pre-delay plus their span, a third of the reverberant energy
    i0, i1 = int(0.02 * SR) + 1, int(0.05 * SR) + 2
    taps = np.flatnonzero(np.abs(ir[i0:i1]) > 4 * np.std(ir[i1 : i1 + 2000]))
    assert len(taps) >= 4
    x = np.random.default_rng(0).standard_normal(SR).astype(np.float32)
    np.testing.assert_array_equal(rz.apply_room(x, SR, 0.0, 0), x)
    y = rz.apply_room(x, SR, 1.2, 5, "distant")
    assert y.dtype == np.float32 and y.shape == x.shape
    assert _power_db(y) == pytest.approx(_power_db(x), abs=0.01)  # the level is kept
    ref = np.convolve(x.astype(np.float64), rz.room_ir(SR, 1.2, 5, "distant"))[: len(x)]
    ref *= np.sqrt(np.mean(x.astype(np.float64) ** 2) / np.mean(ref**2))
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-4 * np.max(np.abs(ref)))
    with pytest.raises(ValueError, match="distance"):
        rz.apply_room(x, SR, 1.0, 0, "far")
    with pytest.raises(ValueError, match="rt60_s"):
        rz.room_ir(SR, -1.0, 0)


# ------------------------------------------------------------------------------------------ noise


@pytest.mark.parametrize("kind", rz.NOISE_KINDS)
@pytest.mark.parametrize("snr", [10.0, 25.0, 40.0])
def test_add_noise_hits_the_asked_snr(kind, snr):
    x = rz.render_instrument(_score(3.0), SR, rz.draw_conditions(1)["instrument"]).astype(np.float32)
    y = rz.add_noise(x, SR, snr, kind, seed=9)
    assert y.dtype == x.dtype and y.shape == x.shape
    measured = _power_db(x) - _power_db(y.astype(np.float64) - x.astype(np.float64))
    assert measured == pytest.approx(snr, abs=0.1)
    np.testing.assert_array_equal(rz.add_noise(x, SR, snr, kind, seed=9), y)


def _spectrum(x, sr):
    P = np.abs(np.fft.rfft(x)) ** 2
    return np.fft.rfftfreq(len(x), 1.0 / sr), P


def test_noise_colours():
    n = 2**18
    f, P = _spectrum(rz.noise_signal(n, SR, "pink", 0), SR)
    sel = (f > 100) & (f < 8000)
    slope = np.polyfit(np.log10(f[sel]), 10 * np.log10(P[sel]), 1)[0]
    assert slope == pytest.approx(-10.0, abs=0.5)  # -3 dB per octave
    f, P = _spectrum(rz.noise_signal(n, SR, "white", 0), SR)
    assert np.polyfit(np.log10(f[sel]), 10 * np.log10(P[sel]), 1)[0] == pytest.approx(0.0, abs=0.5)
    for seed in range(4):
        f, P = _spectrum(rz.noise_signal(n, SR, "hum", seed), SR)
        mains = f[np.argmax(P)]
        assert min(abs(mains - 50), abs(mains - 60)) < 0.5
        harmonics = sum(P[np.abs(f - h * round(mains)) < 2].sum() for h in range(1, 8))
        assert harmonics / P.sum() > 0.99
    f, P = _spectrum(rz.noise_signal(n, SR, "room", 0), SR)
    assert P[f < 600].sum() / P.sum() > 0.8  # a room tone is mostly rumble
    assert 0.005 < P[f > 2000].sum() / P.sum() < 0.1  # and some hiss
    for kind in rz.NOISE_KINDS:
        assert _power_db(rz.noise_signal(n, SR, kind, 3)) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="noise kind"):
        rz.add_noise(np.ones(10), SR, 10.0, "brown", 0)


@pytest.mark.parametrize("snr", [-5.0, 0.0, 6.0, 20.0])
def test_mix_at_snr(snr):
    rng = np.random.default_rng(2)
    s, o = rng.standard_normal(5000), 3.0 * rng.standard_normal(6000)
    y = rz.mix_at_snr(s, o, snr)
    assert y.dtype == np.float64 and len(y) == len(s)
    other = y - s
    assert _power_db(s) - _power_db(other) == pytest.approx(snr, abs=0.1)
    g = other / o[: len(s)]
    assert np.ptp(g) < 1e-9 * abs(np.mean(g))  # the other signal, only scaled
    y32 = rz.mix_at_snr(s.astype(np.float32), o, snr)
    assert y32.dtype == np.float32
    noise = y32.astype(np.float64) - s.astype(np.float32)
    assert _power_db(s.astype(np.float32)) - _power_db(noise) == pytest.approx(snr, abs=0.1)
    np.testing.assert_array_equal(rz.mix_at_snr(s, np.zeros(10), snr), s)


# -------------------------------------------------------------------------------- accompaniment


@pytest.mark.parametrize("timbre", rz.TIMBRES)
def test_accompaniment_plays_the_scores_harmony(timbre):
    # a held C major chord in the violin: the accompaniment's energy is in C, E and G
    sc = Score([Note(72, 0.0, 8.0, 90), Note(76, 0.0, 8.0, 80), Note(79, 0.0, 8.0, 80)])
    a = rz.accompaniment(sc, SR, 8 * SR, 1, timbre)
    assert a.shape == (8 * SR,) and _power_db(a) == pytest.approx(0.0, abs=1e-9)
    f, P = _spectrum(a, SR)
    sel = (f > 50) & (f < 5000)
    pc = np.rint(12 * np.log2(f[sel] / 440.0) + 69).astype(int) % 12
    chroma = np.bincount(pc, P[sel], 12)
    assert chroma[[0, 4, 7]].sum() / chroma.sum() > 0.9
    # under and into the violin's range: the strongest partial lies between MIDI 36 and 71
    fund = f[sel][np.argmax(P[sel])]
    assert 36 - 0.5 <= 12 * np.log2(fund / 440.0) + 69 <= 71 + 0.5
    gen = rz.accompaniment(None, SR, 4 * SR, 2, timbre)
    assert _power_db(gen) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_array_equal(gen, rz.accompaniment(None, SR, 4 * SR, 2, timbre))
    with pytest.raises(ValueError, match="timbre"):
        rz.accompaniment(sc, SR, 100, 0, "organ")


# ------------------------------------------------------------------------------------------ chain


def _plain_chain(**kw) -> dict:
    c = {"eq_tilt_db_per_octave": 0.0, "lowcut_hz": 20.0, "highcut_hz": None, "codec_lowpass_hz": None,
         "sample_rate_hz": None, "gain_db": 0.0, "clip_drive": None, "compress_threshold_db": -20.0,
         "compress_ratio": None, "dc_offset": 0.0}  # fmt: skip
    c.update(kw)
    return c


def _tone(freqs, sr=SR, seconds=2.0):
    t = np.arange(int(sr * seconds)) / sr
    return sum(np.sin(2 * np.pi * f * t) for f in freqs)


def _band_db(y, sr, lo, hi):
    f, P = _spectrum(y, sr)
    return 10 * np.log10(P[(f >= lo) & (f < hi)].sum() + 1e-30)


def test_chain_gain_tilt_and_dc():
    x = _tone([500.0, 2000.0])
    for gain in (-30.0, -10.0, 10.0):
        y = rz.apply_chain(x, SR, _plain_chain(gain_db=gain))
        assert float(np.max(np.abs(y))) == pytest.approx(0.5 * 10 ** (gain / 20), rel=0.01)
    flat = rz.apply_chain(x, SR, _plain_chain())
    tilted = rz.apply_chain(x, SR, _plain_chain(eq_tilt_db_per_octave=3.0))
    # two octaves apart: +3 dB per octave lifts 2 kHz against 500 Hz by 6 dB
    rel = (_band_db(tilted, SR, 1900, 2100) - _band_db(tilted, SR, 450, 550)) - (
        _band_db(flat, SR, 1900, 2100) - _band_db(flat, SR, 450, 550)
    )
    assert rel == pytest.approx(6.0, abs=0.2)
    y = rz.apply_chain(x, SR, _plain_chain(dc_offset=0.015))
    assert float(np.mean(y)) == pytest.approx(0.015 + float(np.mean(flat)), abs=1e-4)


def test_chain_filters_codec_and_sample_rate():
    sr = 48000
    x = np.random.default_rng(0).standard_normal(sr * 2)
    base = rz.apply_chain(x, sr, _plain_chain())
    codec = rz.apply_chain(x, sr, _plain_chain(codec_lowpass_hz=10000.0))
    assert _band_db(codec, sr, 12000, 24000) - _band_db(base, sr, 12000, 24000) < -40
    assert abs(_band_db(codec, sr, 1000, 8000) - _band_db(base, sr, 1000, 8000)) < 0.5
    low = rz.apply_chain(x, sr, _plain_chain(sample_rate_hz=16000))
    assert _band_db(low, sr, 9000, 24000) - _band_db(base, sr, 9000, 24000) < -40  # past the transition band
    assert abs(_band_db(low, sr, 1000, 7000) - _band_db(base, sr, 1000, 7000)) < 0.5
    high = rz.apply_chain(x, sr, _plain_chain(sample_rate_hz=96000))
    assert abs(_band_db(high, sr, 1000, 20000) - _band_db(base, sr, 1000, 20000)) < 0.2
    cut = rz.apply_chain(x, sr, _plain_chain(lowcut_hz=300.0, highcut_hz=4000.0))
    # 2nd-order: 12 dB per octave beyond the corners, against the pass band (the level is set after them)
    def drop(lo, hi):
        return (_band_db(cut, sr, lo, hi) - _band_db(cut, sr, 1000, 2000)) - (
            _band_db(base, sr, lo, hi) - _band_db(base, sr, 1000, 2000)
        )

    assert drop(60, 80) < -20 and drop(15000, 17000) < -20
    assert abs(drop(1000, 2000)) < 1e-6


def test_chain_compression_and_soft_clipping():
    t = np.arange(SR * 2) / SR
    x = np.sin(2 * np.pi * 440 * t) * np.where(t < 1.0, 1.0, 0.1)
    y = rz.compress(x, SR, threshold_db=-10.0, ratio=4.0)
    loud = 20 * np.log10(np.std(y[int(0.5 * SR) : int(0.9 * SR)]) / np.std(x[int(0.5 * SR) : int(0.9 * SR)]))
    quiet = 20 * np.log10(np.std(y[int(1.5 * SR) :]) / np.std(x[int(1.5 * SR) :]))
    assert loud == pytest.approx(-10.0 * (1 - 1 / 4.0), abs=0.3)  # 10 dB over the threshold, ratio 4
    assert quiet == pytest.approx(0.0, abs=0.05)
    pre = rz.apply_chain(x, SR, _plain_chain(gain_db=10.0)).astype(np.float64)
    assert np.max(np.abs(pre)) == pytest.approx(0.5 * 10 ** 0.5, rel=0.01)  # over full scale
    clipped = rz.apply_chain(x, SR, _plain_chain(gain_db=10.0, clip_drive=4.0))
    assert np.max(np.abs(clipped)) <= 1 / 4.0 + 1e-6
    np.testing.assert_allclose(clipped, np.tanh(4.0 * pre) / 4.0, rtol=0, atol=4 * EPS32)


# ------------------------------------------------------------------------------------- instrument


def _centroid(y, sr):
    f, P = _spectrum(y, sr)
    return float((f * P).sum() / P.sum())


def test_the_instrument_draws_change_the_sound_as_they_claim():
    sc = Score([Note(69, 0.1, 3.1, 90)], "a4")
    inst = dict(rz.draw_conditions(0)["instrument"])
    inst.update(vibrato_depth_semitones=0.0, portamento_prob=0.0, swell_db=0.0, phrase_swell_db=0.0, bow_noise=0.0,
                scratch=0.0)  # fmt: skip
    dark = rz.render_instrument(sc, SR, {**inst, "spectral_tilt": 0.6})
    bright = rz.render_instrument(sc, SR, {**inst, "spectral_tilt": -0.35})
    assert _centroid(bright, SR) > 1.3 * _centroid(dark, SR)
    # vibrato: the fundamental's frequency swings at the drawn rate, by about the drawn depth
    vib = rz.render_instrument(sc, SR, {**inst, "vibrato_depth_semitones": 0.4, "vibrato_rate_hz": 6.0,
                                        "vibrato_delay_s": 0.1})  # fmt: skip
    band = sps.sosfiltfilt(sps.butter(4, [380, 500], btype="bandpass", fs=SR, output="sos"), vib)
    phase = np.unwrap(np.angle(sps.hilbert(band)))
    inst_f = np.diff(phase) * SR / (2 * np.pi)
    seg = inst_f[int(1.0 * SR) : int(2.8 * SR)]
    semis = 12 * np.log2(seg / 440.0)
    depth = 0.5 * (np.percentile(semis, 99) - np.percentile(semis, 1))
    assert 0.25 < depth < 0.55  # 0.4 x a per-note factor of 0.7-1.2
    P = np.abs(np.fft.rfft(semis - semis.mean(), n=20 * SR)) ** 2  # zero-padded: 0.05 Hz bins
    f = np.fft.rfftfreq(20 * SR, 1.0 / SR)
    assert f[np.argmax(P[: np.searchsorted(f, 20)])] == pytest.approx(6.0, abs=0.45)  # 6 x 0.93-1.07
    still = rz.render_instrument(sc, SR, inst)
    band = sps.sosfiltfilt(sps.butter(4, [380, 500], btype="bandpass", fs=SR, output="sos"), still)
    freq = np.diff(np.unwrap(np.angle(sps.hilbert(band))))[int(1.0 * SR) : int(2.8 * SR)] * SR / (2 * np.pi)
    semis0 = 12 * np.log2(freq / 440)
    assert 0.5 * (np.percentile(semis0, 99) - np.percentile(semis0, 1)) < 0.08  # only the slow drift
