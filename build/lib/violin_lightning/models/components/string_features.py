"""Fingertip-to-string coordinates: where each left fingertip lies relative to each string.

Pitch on a violin is set by where a finger stops a string, ``n = -12 log2(1 - d/L)`` semitones above
the open string at distance ``d`` from the nut (``instrument.stop_distance``). In raw violin-local
joint coordinates that is a nonlinear function of a few centimetres of fingertip position, which a
network has to learn to resolve to about a semitone (1-2 cm near the nut). :class:`StringCoordinates`
hands it over directly, for every left fingertip ``k`` and string ``s`` (G, D, A, E):

* ``n[k, s]``: the fingertip's position along the string, from the nut, in semitones (continuous;
  the distance is clamped to ``[-0.25 L, 0.9 L]`` so that the logarithm stays finite);
* ``lat[k, s]``, ``up[k, s]``: its offset from the string line across the fingerboard (towards the G
  string) and away from it (towards the player's eye, out of the fingerboard), metres;
* ``logh[k, s]``: ``log(sqrt(lat² + up²) + 1 mm)``, the log distance to the string line (a finger
  stops the string when it is near it relative to the others).

The geometry is the instrument model's (:mod:`violin_lightning.instrument`): nut points and string
directions in the violin frame. Everything is differentiable in ``x``, so L_ARD can pass gradients
through it. These are input features of A (``AudioGeneratorModule(string_features=True)``), not a
decoder: A still learns which fingertip stops which string and when notes start.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from violin_lightning import instrument, skeleton

#: Features per (fingertip, string): semitones along the string, lateral and vertical offset, log distance.
N_STRING_FEATURES = 4
#: Added to the distance to the string line before the logarithm (m).
LOG_DISTANCE_FLOOR = 1e-3


class StringCoordinates(nn.Module):
    """Fingertips ``tips [..., K, 3]`` violin-local (metres) -> ``[..., K, 4, 4]``: for each fingertip
    and the strings G, D, A, E the features ``(n, lat, up, logh)`` of the module docstring.
    :meth:`from_motion` takes the model tensor ``[..., 77, 3]`` and picks the left fingertips."""

    def __init__(self) -> None:
        super().__init__()
        nut = torch.as_tensor(instrument.nut_points(), dtype=torch.float64)  # [4, 3]; cast at use
        along = torch.as_tensor(-instrument.string_directions(), dtype=torch.float64)  # nut -> bridge
        up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        lateral = torch.linalg.cross(up.expand_as(along), along)
        lateral = lateral / lateral.norm(dim=-1, keepdim=True)
        # Orient the lateral axis towards +y (the G string side) and the vertical axis towards +z.
        lateral = lateral * torch.where(lateral[:, 1:2] < 0, -1.0, 1.0)
        vertical = torch.linalg.cross(along, lateral)
        vertical = vertical * torch.where(vertical[:, 2:3] < 0, -1.0, 1.0)
        self.register_buffer("nut", nut, persistent=False)
        self.register_buffer("along", along, persistent=False)
        self.register_buffer("lateral", lateral, persistent=False)
        self.register_buffer("vertical", vertical, persistent=False)

    def from_motion(self, x: Tensor) -> Tensor:
        """Features ``[..., 4, 4, 4]`` of the left fingertips (:data:`skeleton.FINGERTIPS_LEFT`) of
        the model tensor ``x [..., 77, 3]``."""
        if x.shape[-2:] != (skeleton.N_ROWS, 3):
            raise ValueError(f"StringCoordinates: expected [..., {skeleton.N_ROWS}, 3], got {tuple(x.shape)}")
        return self(x[..., list(skeleton.FINGERTIPS_LEFT), :])

    def forward(self, tips: Tensor) -> Tensor:
        if tips.shape[-1] != 3:
            raise ValueError(f"StringCoordinates: expected fingertips [..., K, 3], got {tuple(tips.shape)}")
        nut = self.nut.to(tips.dtype)
        rel = tips[..., :, None, :] - nut  # [..., K, 4, 3]
        d = (rel * self.along.to(tips.dtype)).sum(-1)
        lat = (rel * self.lateral.to(tips.dtype)).sum(-1)
        up = (rel * self.vertical.to(tips.dtype)).sum(-1)
        length = instrument.STRING_LENGTH
        frac = d.clamp(-0.25 * length, 0.9 * length) / length
        n = -12.0 * torch.log2(1.0 - frac)
        logh = torch.log(torch.sqrt(lat * lat + up * up + 1e-12) + LOG_DISTANCE_FLOOR)
        return torch.stack([n, lat, up, logh], dim=-1)


#: Candidates per frame: every (left fingertip, string) stop plus the four open strings.
N_CANDIDATES = 4 * 4 + 4


class PitchCandidates(nn.Module):
    """Where the pitches a violinist could be playing lie on the pitch axis, as kernels.

    A frame offers :data:`N_CANDIDATES` candidate pitches: for each left fingertip ``k`` and string
    ``s`` the open pitch of ``s`` plus the fingertip's (continuous) position along ``s`` in
    semitones, ``OPEN[s] + n[k, s]``, and the four open strings. :meth:`forward` spreads each over
    the pitch bins ``pitch_min..pitch_max`` with a Gaussian of width ``sigma`` semitones, giving
    ``[..., C, P]``. A head that weighs these kernels with per-frame gates (which fingertip on
    which string sounds, a question about the hand's shape and the bow, not about the melody)
    reads the pitch from the geometry and so generalises to pitches and pieces the training data
    rarely plays. With ``sigma = 0.35`` a candidate exactly on a semitone gives the neighbouring bins
    ``exp(-1 / (2 sigma²))`` ≈ 0.017 of its own bin's weight. Differentiable in the semitone
    positions, so L_ARD's gradient reaches the fingertips through it.
    """

    def __init__(self, pitch_min: int, pitch_max: int, sigma: float = 0.35) -> None:
        super().__init__()
        if not sigma > 0:
            raise ValueError(f"PitchCandidates: sigma must be > 0 semitones, got {sigma}")
        self.sigma = float(sigma)
        self.register_buffer("open", torch.tensor(instrument.OPEN_STRINGS, dtype=torch.float32), persistent=False)
        self.register_buffer(
            "pitches", torch.arange(int(pitch_min), int(pitch_max) + 1, dtype=torch.float32), persistent=False
        )

    def candidates(self, n: Tensor) -> Tensor:
        """Stop semitones ``n [..., K, 4]`` (fingertip × string, from :class:`StringCoordinates`) ->
        candidate MIDI pitches ``[..., K*4 + 4]`` (fingertip-major, then the open strings)."""
        open_ = self.open.to(n.dtype)
        stops = (open_ + n).flatten(-2)
        return torch.cat([stops, open_.expand(*n.shape[:-2], 4)], dim=-1)

    def forward(self, n: Tensor) -> Tensor:
        """``n [..., K, 4]`` -> kernels ``[..., K*4 + 4, P]`` in [0, 1]."""
        c = self.candidates(n)
        delta = self.pitches.to(n.dtype) - c[..., None]
        return torch.exp(-0.5 * (delta / self.sigma) ** 2)
