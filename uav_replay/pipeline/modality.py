"""Modality switch: RGB while the camera's ISO is low, thermal when it is high, with hysteresis.

The paper switches to thermal at ISO >= 6400. A real iPhone XS never reports that (its range is
about 24-2304), so the threshold is a setting. Hysteresis has two parts: a band (switch to
thermal at ``iso >= threshold + band/2``, back to RGB at ``iso < threshold - band/2``) and a
count (the other side must hold for ``hold_frames`` consecutive frames), so one noisy frame does
not flap the choice. Frames whose ISO is inside the band are "both usable": both detectors
should run there for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

RGB = "rgb"
THERMAL = "thermal"


@dataclass(frozen=True, slots=True)
class ModalityParams:
    """:param iso_threshold: ISO at which thermal takes over (paper: 6400).
    :param band_iso: width of the hysteresis band centred on the threshold (ISO units, >= 0).
    :param hold_frames: consecutive frames beyond the band's far edge needed to switch (>= 1).
    :param start: modality before the first frame (``"rgb"`` or ``"thermal"``).
    """

    iso_threshold: float = 6400.0
    band_iso: float = 1600.0
    hold_frames: int = 3
    start: str = RGB

    def __post_init__(self) -> None:
        if self.band_iso < 0 or self.hold_frames < 1 or self.start not in (RGB, THERMAL):
            raise ValueError(f"expected band_iso >= 0, hold_frames >= 1, start in (rgb, thermal), found "
                             f"{self.band_iso}, {self.hold_frames}, {self.start!r}")


@dataclass(frozen=True, slots=True)
class ModalityDecision:
    """:param modality: ``"rgb"`` or ``"thermal"``: the detector whose output is used.
    :param both_usable: the ISO is inside the hysteresis band: run both for comparison.
    :param switched: the modality changed at this frame.
    :param pending: consecutive frames so far that argue for the other modality.
    """

    iso: float
    modality: str
    both_usable: bool
    switched: bool
    pending: int


class ModalitySwitch:
    """Call :meth:`step` once per RGB frame with the frame's ISO."""

    def __init__(self, params: ModalityParams = ModalityParams()) -> None:
        self.params = params
        self._mode = params.start
        self._pending = 0

    @property
    def modality(self) -> str:
        return self._mode

    def step(self, iso: float) -> ModalityDecision:
        p = self.params
        iso = float(iso)
        hi, lo = p.iso_threshold + p.band_iso / 2, p.iso_threshold - p.band_iso / 2
        if p.band_iso == 0:
            wants_other = (iso >= p.iso_threshold) if self._mode == RGB else (iso < p.iso_threshold)
        else:
            wants_other = iso >= hi if self._mode == RGB else iso < lo
        self._pending = self._pending + 1 if wants_other else 0
        switched = False
        if self._pending >= p.hold_frames:
            self._mode = THERMAL if self._mode == RGB else RGB
            self._pending = 0
            switched = True
        both = p.band_iso > 0 and lo <= iso < hi
        return ModalityDecision(iso, self._mode, both, switched, self._pending)
