"""The segmenter as both the live service and the offline pipeline drive it.

The core's sample rate comes from the stream itself, so the :class:`Segmenter` is created at
the first batch; tag reads seen before it are held and handed over then. Keeping this in one
place is what makes ``walkweigh process`` give exactly the live crossings.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.segment.crossings import Crossing, Segmenter, SegmenterParams, check_learned_state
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
    weigh_unread : bool
        See :class:`SegmenterParams` (``[segment]`` setting).
    learned_state : dict, optional
        What a segmenter learned before (:meth:`Segmenter.learned_state`), to start from;
        checked here (``ValueError``), so a bad file is told before any sample.
    """

    def __init__(self, min_alone_s: float, long_crossing_s: float,
                 reference_weight: Callable[[str], float | None], trace: bool = True,
                 weight_tol_rel: float = SegmenterParams.weight_tol_rel,
                 crowd_tol_rel: float = SegmenterParams.crowd_tol_rel,
                 max_bridge_s: float = SegmenterParams.max_bridge_s,
                 learned_state: object | None = None,
                 weigh_unread: bool = SegmenterParams.weigh_unread) -> None:
        self._min_alone_s = min_alone_s
        self._long_crossing_s = long_crossing_s
        self._core_settings = {"weight_tol_rel": weight_tol_rel, "crowd_tol_rel": crowd_tol_rel,
                               "max_bridge_s": max_bridge_s, "weigh_unread": weigh_unread}
        self._reference = reference_weight
        self._trace = trace
        self.segmenter: Segmenter | None = None
        self._pending: list[tuple[int, str]] = []
        self._initial = check_learned_state(learned_state) if learned_state is not None else None

    @classmethod
    def from_settings(cls, seg: SegmentSettings, reference_weight: Callable[[str], float | None],
                      trace: bool = True, learned_state: object | None = None) -> SegmentStream:
        """The stream the ``[segment]`` settings describe."""
        return cls(seg.min_alone_s, seg.long_crossing_s, reference_weight, trace,
                   weight_tol_rel=seg.weight_tol_rel, crowd_tol_rel=seg.crowd_tol_rel,
                   max_bridge_s=seg.max_bridge_s, learned_state=learned_state,
                   weigh_unread=seg.weigh_unread)

    def learned_state(self) -> dict[str, object] | None:
        """The segmenter's :meth:`Segmenter.learned_state`.

        Before the first batch: the state it will start from, or None.
        """
        if self.segmenter is None:
            return None if self._initial is None else dict(self._initial)
        return self.segmenter.learned_state()

    def samples(self, t_ns: np.ndarray, force_kg: np.ndarray, rate_hz: float) -> list[Crossing]:
        """Add one batch of samples (int64 ns, float64 kg)."""
        out: list[Crossing] = []
        if self.segmenter is None:
            params = SegmenterParams(rate_hz=rate_hz, min_alone_s=self._min_alone_s,
                                     long_crossing_s=self._long_crossing_s, **self._core_settings)
            self.segmenter = Segmenter(params, self._reference, trace=self._trace)
            if self._initial is not None:
                self.segmenter.restore_learned(self._initial)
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


def read_learned_file(path: str | Path) -> dict[str, object] | None:
    """The learned state kept in ``path`` (see :func:`write_learned_file`), None if there is none.

    ``ValueError`` names the file and what is wrong with it (not JSON, another version, a
    value out of range).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    try:
        return check_learned_state(json.loads(text))
    except (ValueError, UnicodeDecodeError) as exc:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path}: not a segmenter learned-state file ({exc})") from None


def write_learned_file(path: str | Path, state: dict[str, object]) -> None:
    """Keep ``state`` in ``path``, atomically: a crash leaves the old file or the new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(state, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
