"""A score performed: the timing, the bow and finger plans in the violin frame, the body, violin,
head, hands and arms in the world, the performed score and its audio, assembled into a
:class:`~violin_lightning.data.take.Take`.

The random draws of one take come from one generator, in this order: the rubato, the finger plan
(vibrato, fingertip tremor), the bow's skew, the torso, the violin's sway. Keeping that order keeps
the takes bit-identical.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from violin_lightning import instrument as ins
from violin_lightning.data.score import Score
from violin_lightning.data.synthetic.body import (
    body_joints,
    place_arms,
    place_hands,
    place_head,
    rest_body,
    torso_motion,
    violin_pose,
)
from violin_lightning.data.synthetic.bowing import bow_in_violin, bow_plan, inclination_of
from violin_lightning.data.synthetic.events import TAIL_S, performed_events, performed_score, playable_score
from violin_lightning.data.synthetic.fingers import finger_plan
from violin_lightning.data.synthetic.style import PerformerStyle, performer_styles
from violin_lightning.data.take import Take

#: The audio of a take: the NumPy violin synthesiser, FluidSynth, or silence.
AUDIO_BACKENDS = ("numpy", "fluidsynth", "silent")


def synthesize_take(
    score: Score, performer: int, seed: int, fps: int = 60, sample_rate: int = 24000, n_performers: int = 6,
    audio: str = "numpy", styles: Sequence[PerformerStyle] | None = None, dtype: type = np.float32,
    plan: dict | None = None,
) -> Take:  # fmt: skip
    """Perform ``score`` as performer ``performer`` (0..n_performers−1 of :func:`performer_styles`,
    or of ``styles``) and return a :class:`Take` in world coordinates (metres; violin and bow poses
    in the world; ``performer = f"p{performer}"``, ``piece = score.name``, ``source = "synthetic"``).

    The take's MIDI is the performed score (validated, lead-in
    :data:`~violin_lightning.data.synthetic.events.LEAD_IN_S`, rubato, double stops and the
    monophonic line as played). ``audio``: ``"numpy"`` (the NumPy violin synthesiser, loudness
    following the bow speed and force), ``"fluidsynth"`` (when installed) or ``"silent"``.
    Deterministic: the same arguments give identical arrays and audio. ``dtype`` of the motion
    arrays (float32 as on disk; float64 for analysis at high frame rates). ``plan``: a dict that
    receives the performed ``events`` and their ``fingering``. Raises ``ValueError`` for an empty or
    unplayable score (naming the piece).
    """
    style = _style_of(performer, n_performers, styles, audio)
    score = playable_score(score)
    rng = np.random.default_rng([int(seed), int(performer), 0x51A])
    ev, fing = performed_events(score, style, fps, rng)
    if plan is not None:  # the caller wants the performance's own plan (the guide's tests)
        plan.update(events=ev, fingering=fing)
    t_end = float(ev.end[-1] + TAIL_S)
    F = int(round(t_end * fps))
    t = np.arange(F) / fps

    # Plans in the violin frame.
    a, v, sigma, beta, lift, loud = bow_plan(ev, fing, style, t_end, fps, rng)
    tips, hb = finger_plan(ev, fing, style, t, rng)
    psi = inclination_of(sigma)
    bow_v = bow_in_violin(a, sigma, beta, lift, style, t, rng)

    # The body, the violin, the head, the hands and the arms in the world.
    s = style.height
    body = rest_body(s)
    torso = torso_motion(body, style, t, a, rng)
    joints = body_joints(torso, body, s)
    violin, sway = violin_pose(torso, s, style, t, fps, loud, psi, rng)
    place_head(joints, violin, torso.R, sway[:, 0])
    bow_w = place_hands(joints, violin, bow_v, tips, hb, a)
    place_arms(joints, torso.R, psi, s, style.elbow_raise)

    performed = performed_score(ev, score)
    wav = _audio(performed, audio, v, beta, F / fps, fps, sample_rate, seed, style)
    return Take(
        joints=joints.astype(dtype),
        violin=violin.astype(dtype),
        bow=bow_w.astype(dtype),
        audio=np.asarray(wav, np.float32),
        sample_rate=int(sample_rate),
        midi=performed.to_pretty_midi(),
        performer=f"p{performer}",
        piece=score.name,
        fps=int(fps),
        source="synthetic",
        name=f"p{performer}_{score.name}",
        extra={"seed": int(seed), "style": style.as_dict(), "slur": [n.slur for n in performed.notes]},
    )


def _style_of(performer: int, n_performers: int, styles: Sequence[PerformerStyle] | None, audio: str):
    """The style of ``performer`` (of ``styles``, else of :func:`performer_styles`), after checking
    ``audio`` and the performer's index."""
    if audio not in AUDIO_BACKENDS:
        raise ValueError(f"audio must be one of {AUDIO_BACKENDS}, got {audio!r}")
    styles = list(styles) if styles is not None else performer_styles(n_performers)
    if not 0 <= performer < len(styles):
        raise ValueError(f"performer {performer} is outside 0..{len(styles) - 1}")
    return styles[performer]


def _audio(
    performed: Score, audio: str, v, beta, duration: float, fps: int, sample_rate: int, seed: int, style
) -> np.ndarray:
    """The take's audio of ``duration`` s: the NumPy synthesiser driven by the bow's speed ``v`` and
    force (from ``v`` and the bow-bridge distance ``beta``), FluidSynth playing the performed score,
    or silence."""
    speed_abs = np.abs(v)
    force = np.where(speed_abs > 1e-4, ins.bow_force(speed_abs, beta), 0.0)
    n = int(round(duration * sample_rate))
    if audio == "silent":
        return np.zeros(n, np.float32)
    from violin_lightning.data import audio as audio_mod

    if audio == "numpy":
        kw = dict(duration=duration, bow_speed=speed_abs, bow_force=force, fps=fps, style=style)
        return audio_mod.render_violin(performed, sample_rate, seed=int(seed), **kw)
    wav = audio_mod.render_audio(performed, backend="fluidsynth", sample_rate=sample_rate, seed=int(seed))
    return np.pad(wav[:n], (0, max(0, n - len(wav))))
