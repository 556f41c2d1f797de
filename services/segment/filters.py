"""Noise filter of thesis §5.1: sliding rectangular-window DFT keeping only the zero frequency.

The thesis multiplies the force signal by a rectangular window ``w(n)`` of length ``L``
(eq. for ``w(n)`` in §5.1), takes the DFT of the windowed part (the ``X(k)`` equation of
§5.1), sets every bin except ``k = 0`` (zero frequency) to zero, inverts, and keeps the
first value of the inverse as the new sample; the window then slides by one sample.

The inverse DFT of a spectrum that holds only ``X(0)`` is the constant ``X(0) / L``, and
``X(0)`` is the plain sum of the window, so the filter is exactly the rectangular moving
average of length ``L``.  Window sums of a stream are computed for a whole chunk at once by
:class:`BlockWindowSum` (sequential cumulative sums that restart every block of samples,
counted from the last reset): O(1) per sample in vectorised numpy, rounding error bounded by
one block, and bit-for-bit the same output however the input is cut into chunks.

Convention (streaming, causal): output ``y[n]`` is the value for the window that *ends*
at input sample ``n``; it therefore describes the signal at ``n - (L - 1) / 2``.  Use an
odd ``L`` so that this delay is a whole number of samples.  Before ``L`` samples have
been seen since the last reset the window holds only the samples seen so far (the
literal definition applied to the shorter window).
"""

from __future__ import annotations

import copy
import math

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


class BlockWindowSum:
    """Sums of the last ``window`` values of a stream, for a whole chunk at a time.

    Parameters
    ----------
    window : int
        Window length ``L`` in samples, >= 1.
    block : int or None, default None
        Length of the summation blocks, counted from the last reset; ``None`` means
        ``max(8 L, 512)`` (long rows make the cumulative sums cheap), and a value below ``L`` is
        raised to ``L``.
    dtype : numpy dtype, default float64
        ``float64`` or ``complex128`` (the sliding DFT sums phase-rotated samples).

    Notes
    -----
    Sample ``s`` (counted from the reset) lies in block ``k = s // B``.  ``H(s)`` is the
    running sum from the block's first sample to ``s``, a sequential cumulative sum, so its
    value does not depend on chunking.  The window ending at ``s`` reaches back at most into
    block ``k - 1`` (``B >= L``)::

        S(s) = H(s) - H(s - L)                       if s - L is in block k
        S(s) = (H(s) - H(s - L)) + T(k - 1)          otherwise (T = the block's total)

    and ``S(s) = H(s)`` while fewer than ``L`` samples have been seen.  Rounding error is that
    of a sum over at most two blocks, whatever the length of the stream.
    """

    def __init__(self, window: int, block: int | None = None, dtype: type = np.float64) -> None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ValueError(f"window must be an integer >= 1, got {window!r}")
        self.window = int(window)
        self.block = max(int(block) if block is not None else max(8 * self.window, 512), self.window)
        self.dtype = np.dtype(dtype)
        self.reset()

    def reset(self) -> None:
        """Forget all values (the next window sums start from an empty window)."""
        self.count = 0
        self._h = self.dtype.type(0)
        self._hist = np.zeros(0, self.dtype)  # H of the last L values

    def copy(self) -> BlockWindowSum:
        """An independent copy (to try a chunk without committing it)."""
        return copy.copy(self)

    def _prefix(self, x: np.ndarray) -> np.ndarray:
        """In-block running sums ``H`` of the new values (continuing the open block)."""
        n, B = x.size, self.block
        out = np.empty(n, self.dtype)
        p0 = self.count % B
        m0 = min(n, B - p0) if p0 else 0
        if m0:
            out[:m0] = np.cumsum(np.concatenate(([self._h], x[:m0])))[1:]
        full = (n - m0) // B
        if full:
            e = m0 + full * B
            out[m0:e] = np.cumsum(x[m0:e].reshape(full, B), axis=1).ravel()
        else:
            e = m0
        if e < n:
            out[e:] = np.cumsum(x[e:])
        return out

    def update(self, x_chunk: np.ndarray) -> np.ndarray:
        """Add values; get, for each, the sum of the window ending at it.

        Parameters
        ----------
        x_chunk : numpy.ndarray, shape (n,)
            New values (finite; the caller handles gaps with :meth:`reset`).

        Returns
        -------
        numpy.ndarray, shape (n,)
            Sum of the last ``min(L, seen)`` values up to and including each one (see
            :meth:`counts` for the window lengths).
        """
        x = np.asarray(x_chunk, dtype=self.dtype).ravel()
        n, L, B = x.size, self.window, self.block
        if n == 0:
            return np.zeros(0, self.dtype)
        c0, nh = self.count, self._hist.size
        h = self._prefix(x)
        ext = np.concatenate((self._hist, h))
        # H(s - L), 0 while fewer than L values have been seen
        if nh == L:
            back = ext[:n]
        else:
            u = nh + np.arange(n) - L
            back = np.where(u >= 0, ext[np.maximum(u, 0)], 0)
        sums = h - back
        # the first L values of each block (but the first block) add their previous block's total
        first = (-c0) % B  # chunk position of the first block start in this chunk
        if 0 < c0 % B < L and c0 >= B:
            k = min(n, L - c0 % B)
            sums[:k] += ext[nh - c0 % B - 1]
        starts = np.arange(first, n, B)
        starts = starts[c0 + starts >= B]
        if starts.size:
            cols = starts[:, None] + np.arange(L)
            ok = cols < n
            sums[cols[ok]] += np.broadcast_to(ext[nh + starts - 1][:, None], cols.shape)[ok]
        self.count += n
        self._h = h[-1]
        self._hist = ext[-L:].copy()
        return sums

    def counts(self, seen: int, n: int) -> np.ndarray | int:
        """Window lengths of ``n`` sums given after ``seen`` values: ``L`` once the window is full."""
        return self.window if seen >= self.window else np.minimum(seen + np.arange(n) + 1, self.window)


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
    State (the running sums of :class:`BlockWindowSum`) lives in the object; call
    :meth:`reset` after a gap in the input.

    """

    def __init__(self, window: int) -> None:
        self._sum = BlockWindowSum(window)
        self.window = self._sum.window

    @property
    def delay(self) -> int:
        """Group delay of the output in samples, ``(L - 1) // 2``."""
        return (self.window - 1) // 2

    def reset(self) -> None:
        """Forget all past samples (start again as if nothing had been fed)."""
        self._sum.reset()

    @property
    def count(self) -> int:
        """Samples fed since the last reset."""
        return self._sum.count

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
        seen = self._sum.count
        sums = self._sum.update(x_chunk)
        return sums / self._sum.counts(seen, sums.size)

    def push(self, v: float) -> float:
        """Feed one finite sample (kg); return the filtered value for the window ending at it."""
        return float(self.update(np.array([v]))[0])

    @property
    def full(self) -> bool:
        """True once ``L`` samples have been seen since the last reset."""
        return self._sum.count >= self.window
