"""The synthetic violinist: a procedural performer that turns a :class:`~violin_lightning.data.score.Score`
into a :class:`~violin_lightning.data.take.Take` (73-joint motion, violin and bow poses, audio, MIDI),
grounded in the instrument geometry of :mod:`violin_lightning.instrument`, and the ``violin-synth``
dataset command.

All lengths in metres, times in seconds, angles in radians unless named ``_deg``. The modules:

* :mod:`.style` — the performers: style parameters drawn per performer (sway, bow usage, rubato,
  posture, height, vibrato, finger heights, bow tilt and skew).
* :mod:`.rest` — the rest posture: every rest constant of the body, the hands and the violin's place.
* :mod:`.smooth` — quintic blends, spline noise and smoothing: every trajectory is C2.
* :mod:`.events` — the timing: the score checked, grouped into events (a note or a double stop),
  warped by the performer's rubato and shifted by the lead-in; the take's MIDI is this *performed*
  score, so motion, audio and MIDI agree.
* :mod:`.fingers` — the left hand: the finger plan (stops, landings, shifts, vibrato) and the hand
  shaped around the fingertips.
* :mod:`.bowing` — the right arm's plan: strokes, speed, contact point, string crossings, bow-bridge
  distance, retakes; the right hand on the frog.
* :mod:`.limbs` — digits as circular arcs, two-bone arms and legs, a hand from its knuckles and tips.
* :mod:`.body` — the body in the world: torso, legs, the violin on the collarbone, the head on the
  chinrest, the hands and the arms.
* :mod:`.performance` — :func:`synthesize_take`: the steps above, assembled into a take with audio.
* :mod:`.dataset` — :func:`make_dataset` (``violin-synth`` is its command line).

The names below are the package's public interface.
"""

from violin_lightning.data.synthetic.bowing import (
    HAIR_MAX,
    HAIR_MIN,
    LIFT,
    MAX_ACCEL,
    OVERSAMPLE,
    PORTATO_STOP_S,
    RETAKE_MIN_S,
    SLUR_GAP_S,
    bow_plan,
    contact_of,
    inclination_of,
    right_hand,
)
from violin_lightning.data.synthetic.dataset import make_dataset
from violin_lightning.data.synthetic.events import (
    CHORD_TOLERANCE_S,
    LEAD_IN_S,
    TAIL_S,
    Events,
    finger_events,
    group_events,
)
from violin_lightning.data.synthetic.fingers import VIBRATO_MIN_S, finger_plan, left_hand
from violin_lightning.data.synthetic.limbs import arc_chain, two_link_elbow
from violin_lightning.data.synthetic.performance import AUDIO_BACKENDS, synthesize_take
from violin_lightning.data.synthetic.smooth import quintic, spline_noise
from violin_lightning.data.synthetic.style import (
    STYLE_RANGES,
    PerformerStyle,
    neutral_style,
    performer_styles,
)

__all__ = [
    "AUDIO_BACKENDS",
    "CHORD_TOLERANCE_S",
    "HAIR_MAX",
    "HAIR_MIN",
    "LEAD_IN_S",
    "LIFT",
    "MAX_ACCEL",
    "OVERSAMPLE",
    "PORTATO_STOP_S",
    "RETAKE_MIN_S",
    "SLUR_GAP_S",
    "STYLE_RANGES",
    "TAIL_S",
    "VIBRATO_MIN_S",
    "Events",
    "PerformerStyle",
    "arc_chain",
    "bow_plan",
    "contact_of",
    "finger_events",
    "finger_plan",
    "group_events",
    "inclination_of",
    "left_hand",
    "make_dataset",
    "neutral_style",
    "performer_styles",
    "quintic",
    "right_hand",
    "spline_noise",
    "synthesize_take",
    "two_link_elbow",
]
