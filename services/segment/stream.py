"""The segmenter as both the live service and the offline pipeline drive it.

The core's sample rate comes from the stream itself, so the :class:`Segmenter` is created at
the first batch; tag reads seen before it are held and handed over then. Keeping this in one
place is what makes ``walkweigh process`` give exactly the live crossings.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from services.segment.crossings import Crossing, Segmenter, SegmenterParams
from shared.config import SegmentSettings


class SegmentStream:
    """Feed batches and tag reads; get crossings as soon as they close.

    Parameters
    ----------
    min_alone_s, long_crossing_s : float
        See :class:`SegmenterParams`.
    reference_weight : callable
        ``tag -> kg or None``: the cow's weight known from earlier days.
    trace : bool
        Keep the detector trace (the live service publishes it; ``process`` does not).
    weight_tol_rel, crowd_tol_rel, max_bridge_s : float
        See :class:`SegmenterParams` (``[segment]`` settings).
    """

    def __init__(self, min_alone_s: float, long_crossing_s: float,
                 reference_weight: Callable[[str], float | None], trace: bool = True,
                 weight_tol_rel: float = SegmenterParams.weight_tol_rel,
                 crowd_tol_rel: float = SegmenterParams.crowd_tol_rel,
                 max_bridge_s: float = SegmenterParams.max_bridge_s) -> None:
        self._min_alone_s = min_alone_s
        self._long_crossing_s = long_crossing_s
        self._core_settings = {"weight_tol_rel": weight_tol_rel, "crowd_tol_rel": crowd_tol_rel,
                               "max_bridge_s": max_bridge_s}
        self._reference = reference_weight
        self._trace = trace
        self.segmenter: Segmenter | None = None
        self._pending: list[tuple[int, str]] = []

    @classmethod
    def from_settings(cls, seg: SegmentSettings, reference_weight: Callable[[str], float | None],
                      trace: bool = True) -> SegmentStream:
        """The stream the ``[segment]`` settings describe."""
        return cls(seg.min_alone_s, seg.long_crossing_s, reference_weight, trace,
                   weight_tol_rel=seg.weight_tol_rel, crowd_tol_rel=seg.crowd_tol_rel,
                   max_bridge_s=seg.max_bridge_s)

    def samples(self, t_ns: np.ndarray, force_kg: np.ndarray, rate_hz: float) -> list[Crossing]:
        """Add one batch of samples (int64 ns, float64 kg)."""
        out: list[Crossing] = []
        if self.segmenter is None:
            params = SegmenterParams(rate_hz=rate_hz, min_alone_s=self._min_alone_s,
                                     long_crossing_s=self._long_crossing_s, **self._core_settings)
            self.segmenter = Segmenter(params, self._reference, trace=self._trace)
            for t, tag in self._pending:
                out += self.segmenter.add_tag(t, tag)
            self._pending.clear()
        out += self.segmenter.add_samples(np.asarray(t_ns, dtype=np.int64),
                                          np.asarray(force_kg, dtype=np.float64))
        return out

    def tag(self, t_ns: int, tag: str) -> list[Crossing]:
        """Add one tag read."""
        if self.segmenter is None:
            self._pending.append((int(t_ns), tag))
            return []
        return self.segmenter.add_tag(int(t_ns), tag)

    def flush(self) -> list[Crossing]:
        """End of input: close what is open."""
        return self.segmenter.flush() if self.segmenter is not None else []
