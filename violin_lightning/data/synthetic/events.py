"""The score as the violinist plays it: notes grouped into events (a note or a double stop), warped
by the performer's rubato, shifted by the lead-in, made playable at the frame rate and fingered.
The take's MIDI is this *performed* score, so motion, audio and MIDI agree."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from violin_lightning import instrument as ins
from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.playable import CHORD_TOLERANCE_S, validate_score
from violin_lightning.data.synthetic.smooth import spline_noise
from violin_lightning.data.synthetic.style import PerformerStyle
from violin_lightning.errors import ScoreWarning

#: Silence before the first note (s), so that the first landing and attack are inside the take.
LEAD_IN_S = 0.3
#: Silence after the last note (s).
TAIL_S = 0.5


@dataclass
class Events:
    """A score as the violinist plays it: events (a note or a double stop) of a monophonic line."""

    start: np.ndarray  # [E] s (performed)
    end: np.ndarray  # [E]
    pitches: list[tuple[int, ...]]
    velocity: np.ndarray  # [E]
    slur: np.ndarray  # [E] group id or -1


def group_events(score: Score) -> Events:
    """The score's notes as :class:`Events`: notes starting within :data:`CHORD_TOLERANCE_S` of each
    other form one event (at most the top two pitches: a double stop), and each event ends where the
    next begins."""
    notes = sorted(score.notes, key=lambda n: (n.start, n.pitch))
    groups: list[list[Note]] = []
    for n in notes:
        if groups and abs(n.start - groups[-1][0].start) < CHORD_TOLERANCE_S:
            groups[-1].append(n)
        else:
            groups.append([n])
    start, end, pitches, vel, slur = [], [], [], [], []
    for g in groups:
        g = sorted(g, key=lambda n: n.pitch)[-2:]  # at most a double stop: the top two
        ps = tuple(sorted({n.pitch for n in g}))
        start.append(g[0].start)
        end.append(max(n.end for n in g))
        pitches.append(ps)
        vel.append(float(np.mean([n.velocity for n in g])))
        slur.append(max(n.slur for n in g))
    start, end = np.array(start), np.array(end)
    end[:-1] = np.minimum(end[:-1], start[1:])  # monophonic line of events
    return Events(start, end, pitches, np.array(vel), np.array(slur, np.int64))


def finger_events(ev: Events, fps: float, name: str = "score") -> ins.Fingering:
    """Make ``ev`` playable at ``fps`` (each event at least a frame long, none overlapping the next;
    in place) and plan its fingering with :func:`instrument.plan_fingering` (shifts inside slurs cost
    more). ``ValueError`` naming ``name`` when a pitch cannot be played."""
    ev.end = np.maximum(ev.end, ev.start + 1.0 / fps)
    ev.end[:-1] = np.minimum(ev.end[:-1], ev.start[1:])
    join = np.zeros(len(ev.start), bool)
    join[1:] = (ev.slur[1:] >= 0) & (ev.slur[1:] == ev.slur[:-1])
    try:
        return ins.plan_fingering(ev.pitches, ev.end - ev.start, join)
    except ValueError as e:
        raise ValueError(f"score {name!r}: {e}") from e


def rubato_warp(rng: np.random.Generator, times: np.ndarray, amount: float, t_end: float) -> np.ndarray:
    """Monotone time warp: integral of a smooth tempo factor ``exp(amount · noise)``."""
    if amount <= 0:
        return times
    grid = np.linspace(0.0, t_end + 1.0, int((t_end + 1.0) * 50) + 8)
    rate = np.exp(amount * spline_noise(rng, grid, 0.25, 1.0)[:, 0])
    warped = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(grid))])
    return np.interp(times, grid, warped)


def playable_score(score: Score) -> Score:
    """``score`` checked and repaired for the violin (:func:`~violin_lightning.data.score.playable.validate_score`,
    its repair warnings silenced); ``ValueError`` naming the piece when it has no notes."""
    if not score.notes:
        raise ValueError(f"score {score.name!r} has no notes")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=ScoreWarning)
        return validate_score(score)


def performed_events(
    score: Score, style: PerformerStyle, fps: int, rng: np.random.Generator
) -> tuple[Events, ins.Fingering]:
    """The events of ``score`` as performed (rubato of ``style``, lead-in :data:`LEAD_IN_S`) and their
    fingering, at ``fps``."""
    ev = group_events(score)
    t_rel = ev.start - ev.start.min()
    warped = rubato_warp(
        rng, np.concatenate([t_rel, ev.end - ev.start.min()]), style.rubato, float(ev.end.max())
    )
    E = len(ev.start)
    ev.start, ev.end = warped[:E] + LEAD_IN_S, warped[E:] + LEAD_IN_S
    return ev, finger_events(ev, fps, score.name)


def performed_score(ev: Events, score: Score) -> Score:
    """The score ``ev`` plays (one note per pitch of each event), with the name and metadata of ``score``."""
    notes = []
    for e in range(len(ev.start)):
        for p in ev.pitches[e]:
            notes.append(
                Note(
                    int(p), float(ev.start[e]), float(ev.end[e]), int(round(ev.velocity[e])), int(ev.slur[e])
                )
            )
    return Score(notes, score.name, dict(score.meta))
