"""Noise filter of thesis §5.1: sliding rectangular-window DFT keeping only the zero frequency.

The thesis multiplies the force signal by a rectangular window ``w(n)`` of length ``L``
(eq. for ``w(n)`` in §5.1), takes the DFT of the windowed part (the ``X(k)`` equation of
§5.1), sets every bin except ``k = 0`` (zero frequency) to zero, inverts, and keeps the
first value of the inverse as the new sample; the window then slides by one sample.

The inverse DFT of a spectrum that holds only ``X(0)`` is the constant ``X(0) / L``, and
``X(0)`` is the plain sum of the window, so the filter is exactly the rectangular moving
average of length ``L``.  That identity is what makes it O(1) per sample: a running sum
updated by the entering and the leaving sample.  The running sum is re-computed exactly
(``math.fsum``) every ``L`` samples, counted from the last reset, so rounding error cannot
accumulate and the output does not depend on how the input is cut into chunks.

Convention (streaming, causal): output ``y[n]`` is the value for the window that *ends*
at input sample ``n``; it therefore describes the signal at ``n - (L - 1) / 2``.  Use an
odd ``L`` so that this delay is a whole number of samples.  Before ``L`` samples have
been seen since the last reset the window holds only the samples seen so far (the
literal definition applied to the shorter window).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


def window_samples(rate_hz: float, duration_s: float) -> int:
    """Convert a window duration to an odd number of samples (at least 1).

    Parameters
    ----------
    rate_hz : float
        Sample rate in Hz, > 0.
    duration_s : float
        Wanted window duration in seconds, > 0.

    Returns
    -------
    int
        The odd sample count closest to ``rate_hz * duration_s`` (odd so that the
        centre of the window is a sample and filter delays are whole samples).

    Raises
    ------
    ValueError
        If ``rate_hz`` or ``duration_s`` is not a finite positive number.

    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a finite number > 0, got {duration_s!r}")
    n = int(round(rate_hz * duration_s))
    if n % 2 == 0:
        n += 1
    return max(n, 1)


class ZeroFrequencyFilter:
    """Streaming §5.1 noise filter (zero-frequency sliding DFT = moving average).

    Parameters
    ----------
    window : int
        Window length ``L`` in samples, >= 1 (odd recommended, see module notes).

    Raises
    ------
    ValueError
        If ``window`` is not an integer >= 1.

    Notes
    -----
    State (the last ``L`` samples and their running sum) lives in the object; call
    :meth:`reset` after a gap in the input.  Cost is O(1) per sample plus an exact
    ``fsum`` of the window once every ``L`` samples (amortised O(1)).

    """

    def __init__(self, window: int) -> None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ValueError(f"window must be an integer >= 1, got {window!r}")
        self.window = int(window)
        self.reset()

    @property
    def delay(self) -> int:
        """Group delay of the output in samples, ``(L - 1) // 2``."""
        return (self.window - 1) // 2

    def reset(self) -> None:
        """Forget all past samples (start again as if nothing had been fed)."""
        self._buf: deque[float] = deque()
        self._sum = 0.0
        self._count = 0  # samples since reset; decides when to resynchronise

    def update(self, x_chunk: np.ndarray) -> np.ndarray:
        """Feed samples, get the filtered samples.

        Parameters
        ----------
        x_chunk : numpy.ndarray, shape (n,)
            Force samples in kg; must be finite (the caller treats NaN/inf as gaps).

        Returns
        -------
        numpy.ndarray, shape (n,), float64
            ``y[i]`` = mean of the (up to ``L``) samples ending at ``x_chunk[i]``.

        """
        x = np.asarray(x_chunk, dtype=np.float64).ravel()
        return np.fromiter((self.push(v) for v in x.tolist()), dtype=np.float64, count=x.size)

    def push(self, v: float) -> float:
        """Feed one finite sample (kg); return the filtered value for the window ending at it."""
        buf = self._buf
        buf.append(v)
        self._sum += v
        if len(buf) > self.window:
            self._sum -= buf.popleft()
        self._count += 1
        if self._count % self.window == 0:
            # exact re-summation: bounded error, and identical for any chunking
            self._sum = math.fsum(buf)
        return self._sum / len(buf)

    @property
    def full(self) -> bool:
        """True once ``L`` samples have been seen since the last reset."""
        return len(self._buf) == self.window
