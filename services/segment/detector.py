"""Transient detector of thesis §5.1 / Fig. 5.4: magnitude of the first non-zero DFT bin.

For every position of a sliding rectangular window of ``L`` samples the thesis takes the
DFT (the ``X(k)`` equation of §5.1) of the *filtered* force signal and keeps
``|X(k=1)|`` (the "first frequency" after zero).  A step of height ``h`` inside the
window gives ``|X(1)| / L = h * |sin(pi p / L)| / (L |sin(pi / L)|)`` for a step ``p``
samples from the window start, a smooth bump that peaks when the step sits in the
middle of the window; a constant (the body weight) gives zero.  Local maxima of the curve
are the transients (step on / step off of a pair of legs).

Streaming form: ``X_n(1)`` is the window sum of ``x[j] * W^{k j}`` (``W = exp(-2 pi i / L)``,
``j`` counted from the last reset) rotated by ``W^{-k (n - L + 1)}``, and the rotation does not change
the magnitude; the window sums come from :class:`~services.segment.filters.BlockWindowSum`
(running sums restarted every ``resync_every`` samples, so rounding error cannot accumulate
and the output is the same for any chunking), O(1) per sample and vectorised per chunk.

Output convention: ``d[n] = |X_n(1)| / L`` in kg (normalised so that it does not depend
on ``L``) for the window that *ends* at sample ``n``; it describes the signal at
``n - (L - 1) / 2``.  During warm-up (fewer than ``L`` samples since reset) the output is
NaN: a partial window is not the thesis' window.

Choice of ``L`` (thesis: "according to the signal length"; a live stream has no length):
two transients closer than ``L`` merge into one bump, so ``L`` must be shorter than the
shortest stage that has to be resolved, the alone-with-four-legs stage of at least
``min_alone_s`` (§5.2 time boundary); and ``L`` must be long enough that gait force
oscillation averages out.  The segmenter uses ``L = min_alone_s / 2`` by default (see
``SegmenterParams.detector_window_s``), validated by ``benchmarks/segmentation.py``.

The search ("where are the transients?") is :func:`find_transients`; whether an interval
between transients is one whole cow is judged elsewhere (``crossings.WholeCowCost``).
"""

from __future__ import annotations

import math

import numpy as np

from services.segment.filters import BlockWindowSum


class SlidingDftMagnitude:
    """Streaming ``|X_n(k)| / L`` over a sliding rectangular window (sliding DFT, per chunk).

    Parameters
    ----------
    window : int
        Window length ``L`` in samples, >= 2.
    k : int, default 1
        DFT bin, ``1 <= k < L`` (the thesis uses the first non-zero bin).
    resync_every : int or None, default None
        Length of the exact summation blocks (see :class:`BlockWindowSum`); ``None`` is its
        default, and values below ``L`` are raised to ``L``.

    Raises
    ------
    ValueError
        If ``window``, ``k`` or ``resync_every`` is out of range.

    """

    def __init__(self, window: int, k: int = 1, resync_every: int | None = None) -> None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 2:
            raise ValueError(f"window must be an integer >= 2, got {window!r}")
        if not isinstance(k, (int, np.integer)) or not 1 <= k < window:
            raise ValueError(f"k must be an integer with 1 <= k < window={window}, got {k!r}")
        if resync_every is not None and (not isinstance(resync_every, (int, np.integer))
                                         or resync_every < 1):
            raise ValueError(f"resync_every must be an integer >= 1, got {resync_every!r}")
        self.window, self.k = int(window), int(k)
        # twiddles W^{k m}, m = 0..L-1 (definition of X(k), §5.1)
        self._twiddle = np.exp(-2j * np.pi * self.k * np.arange(self.window) / self.window)
        self._sum = BlockWindowSum(self.window, resync_every, np.complex128)
        self.resync_every = self._sum.block
        self._tiled = self._twiddle  # the twiddles repeated, long enough for a chunk

    @property
    def delay(self) -> int:
        """Samples between the window end and its centre, ``(L - 1) // 2``."""
        return (self.window - 1) // 2

    @property
    def step_gain(self) -> float:
        """Peak ``|X(k)| / L`` per kg of an ideal step at the window centre (about 1/pi)."""
        n = self.window // 2
        return float(abs(np.sum(self._twiddle[n:])) / self.window)

    def reset(self) -> None:
        """Forget all past samples; the next ``L - 1`` outputs are NaN (warm-up)."""
        self._sum.reset()

    @property
    def block(self) -> int:
        """Samples per summation block: :meth:`jump` goes to a multiple of it."""
        return self._sum.block

    def jump(self, count: int) -> None:
        """Start again as if ``count`` samples (a multiple of :attr:`block`) had been fed.

        The outputs from the ``L``-th sample after the jump on are exactly those of the
        uninterrupted stream (a window reaches back at most into the block before its own);
        the first ``L`` are not, and are for the caller to drop.
        """
        if count % self.block:
            raise ValueError(f"count must be a multiple of {self.block}, got {count}")
        self._sum.reset()
        self._sum.count = count

    def update(self, x_chunk: np.ndarray) -> np.ndarray:
        """Feed samples, get the detector values.

        Parameters
        ----------
        x_chunk : numpy.ndarray, shape (n,)
            Input samples (kg), finite.

        Returns
        -------
        numpy.ndarray, shape (n,), float64
            ``|X(k)| / L`` for the window ending at each input sample; NaN in warm-up.

        """
        x = np.asarray(x_chunk, dtype=np.float64).ravel()
        seen, L = self._sum.count, self.window
        p0 = seen % L
        if self._tiled.size < p0 + x.size:
            self._tiled = np.tile(self._twiddle, (p0 + x.size) // L + 2)
        out = np.abs(self._sum.update(x * self._tiled[p0 : p0 + x.size])) / L
        if seen < L - 1:
            out[: L - 1 - seen] = np.nan
        return out

    def push(self, v: float) -> float:
        """Feed one finite sample; give ``|X(k)|/L`` for the window ending here (NaN: warm-up)."""
        return float(self.update(np.array([v]))[0])


def find_transients(
    detector: np.ndarray,
    min_prominence: float,
    min_distance: int = 1,
    max_count: int | None = None,
) -> np.ndarray:
    """Local maxima of the detector curve that stand out by a prominence rule.

    Parameters
    ----------
    detector : numpy.ndarray, shape (n,)
        Detector curve (kg); NaN entries (warm-up, gaps) never hold a peak.
    min_prominence : float
        Minimum peak prominence in kg (scipy's definition: height above the higher of
        the two minima that separate the peak from higher terrain), > 0.  Relative
        thresholds are made by the caller (fraction of the load level).
    min_distance : int, default 1
        Minimum number of samples between peaks (>= 1).
    max_count : int or None
        Keep at most this many peaks, the most prominent ones (the thesis keeps the
        two largest for a single crossing, six per section in a crowd).

    Returns
    -------
    numpy.ndarray, shape (m,), int64
        Indices into ``detector`` of the chosen peaks, ascending.

    Raises
    ------
    ValueError
        If ``min_prominence <= 0``, ``min_distance < 1`` or ``max_count < 1``.

    """
    if not min_prominence > 0:
        raise ValueError(f"min_prominence must be > 0, got {min_prominence!r}")
    if min_distance < 1:
        raise ValueError(f"min_distance must be >= 1, got {min_distance!r}")
    if max_count is not None and max_count < 1:
        raise ValueError(f"max_count must be >= 1 or None, got {max_count!r}")
    d = np.asarray(detector, dtype=np.float64)
    if d.size < 3:
        return np.zeros(0, dtype=np.int64)
    # NaN becomes a deep valley: it separates peaks and is never one itself
    d = np.where(np.isfinite(d), d, -1.0)
    peaks = local_maxima(d)
    if min_distance > 1 and peaks.size > 1:
        peaks = _apart(peaks, d[peaks], min_distance)
    prom = prominences(d, peaks)
    peaks, prom = peaks[prom >= min_prominence], prom[prom >= min_prominence]
    if max_count is not None and peaks.size > max_count:
        keep = np.argsort(-prom, kind="stable")[:max_count]
        peaks = np.sort(peaks[keep])
    return peaks.astype(np.int64)


# The three steps below are those of ``scipy.signal.find_peaks(x, distance=, prominence=)``, in its
# order and with its tie rules (a test holds them equal on random and flat-topped signals):
# importing scipy.signal costs every command a second of start-up, a quarter of a day's process.

def local_maxima(x: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of ``x``; a flat top gives its middle sample (rounded down).

    A maximum is a run of equal samples with a lower sample on both sides; runs touching
    either end of ``x`` are not maxima.
    """
    n = x.size
    if n < 3:
        return np.zeros(0, np.int64)
    change = np.flatnonzero(x[1:] != x[:-1]) + 1
    start = np.concatenate(([0], change))
    end = np.concatenate((change - 1, [n - 1]))
    inner = (start >= 1) & (end <= n - 2)
    start, end = start[inner], end[inner]
    top = x[start]
    peak = (x[start - 1] < top) & (x[end + 1] < top)
    return ((start[peak] + end[peak]) // 2).astype(np.int64)


def _apart(peaks: np.ndarray, height: np.ndarray, distance: int) -> np.ndarray:
    """Keep the higher of any two peaks closer than ``distance`` samples, highest first."""
    keep = np.ones(peaks.size, bool)
    pos = peaks.tolist()
    for j in np.argsort(height)[::-1].tolist():
        if not keep[j]:
            continue
        k = j - 1
        while k >= 0 and pos[j] - pos[k] < distance:
            keep[k] = False
            k -= 1
        k = j + 1
        while k < len(pos) and pos[k] - pos[j] < distance:
            keep[k] = False
            k += 1
    return peaks[keep]


def prominences(x: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """Topographic prominence of each peak: its height above the higher of its two bases.

    A base is the lowest sample between the peak and the nearest strictly higher sample on
    that side (or the end of ``x``).
    """
    out = np.empty(peaks.size)
    for m, p in enumerate(peaks.tolist()):
        h = x[p]
        higher = np.flatnonzero(x[:p] > h)
        lo = higher[-1] + 1 if higher.size else 0
        higher = np.flatnonzero(x[p + 1 :] > h)
        hi = p + 1 + higher[0] if higher.size else x.size
        out[m] = h - max(x[lo : p + 1].min(), x[p:hi].min())
    return out


def mean_shift_curve(x: np.ndarray, half: int) -> np.ndarray:
    """Two-window mean shift of a whole array: the offline twin of :class:`MeanShiftDetector`.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,)
        Signal, kg (filtered load); NaN makes every window that holds it NaN.
    half : int
        Samples in each of the two windows, >= 1.

    Returns
    -------
    numpy.ndarray, shape (n,), float64
        ``out[k] = |mean(x[k:k + half]) - mean(x[k - half:k])|`` for
        ``half <= k <= n - half`` (a step between samples ``k - 1`` and ``k`` gives its
        height), NaN elsewhere.  Used with a window longer than the streaming detector's
        to find gradual transients (a slow cow's legs leaving one by one) whose detector
        bump is too flat to stand out.

    Raises
    ------
    ValueError
        If ``half < 1``.
    """
    if half < 1:
        raise ValueError(f"half must be >= 1, got {half!r}")
    v = np.asarray(x, dtype=np.float64).ravel()
    out = np.full(v.size, np.nan)
    if v.size < 2 * half:
        return out
    c = np.concatenate(([0.0], np.cumsum(np.where(np.isfinite(v), v, 0.0))))
    bad = np.concatenate(([0], np.cumsum(~np.isfinite(v))))
    k = np.arange(half, v.size - half + 1)
    right = (c[k + half] - c[k]) / half
    left = (c[k] - c[k - half]) / half
    nbad = bad[k + half] - bad[k - half]
    out[k] = np.where(nbad == 0, np.abs(right - left), np.nan)
    return out


def window_std(x: np.ndarray, n: int) -> np.ndarray:
    """Standard deviation of every ``n``-sample window: ``out[i] = std(x[i:i + n])``.

    Parameters
    ----------
    x : numpy.ndarray, shape (m,)
        Finite signal.
    n : int
        Window length, >= 1.

    Returns
    -------
    numpy.ndarray, shape (max(m - n + 1, 0),), float64
        Cumulative sums of the signal less its mean (so a large level does not cost
        precision); tiny negative variances from rounding are clipped to 0.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    z = np.asarray(x, dtype=np.float64).ravel()
    if z.size < n:
        return np.empty(0)
    z = z - z.mean()
    c1 = np.concatenate(([0.0], np.cumsum(z)))
    c2 = np.concatenate(([0.0], np.cumsum(z * z)))
    m = (c1[n:] - c1[:-n]) / n
    return np.sqrt(np.maximum((c2[n:] - c2[:-n]) / n - m * m, 0.0))


def swing_shift_curve(x: np.ndarray, half: int, floor: float) -> np.ndarray:
    """Two-window change of the load's swing: where a straddling stage meets a standing one.

    While one cow stands on the platform with all four legs, a lifted hoof moves its load to
    her other hooves, all on the platform, so the total hardly swings; while a cow straddles
    an edge, the same gait moves load between the platform and the ground and the total
    swings by a large part of a hoof's load.  At a slow walk the legs step on and off one by
    one over a stride and the mean hardly changes between such stages, but the swing does.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,)
        Signal, kg (filtered load); NaN makes every window that holds it NaN.
    half : int
        Samples in each of the two windows, >= 2.
    floor : float
        Standard deviation below which a window counts as still, kg (>= 0): the ratio of
        two still windows is noise, not a change of stage.

    Returns
    -------
    numpy.ndarray, shape (n,), float64
        ``out[k] = |log(max(s_r, floor) / max(s_l, floor))|`` with ``s_l``, ``s_r`` the
        standard deviations of ``x[k - half:k]`` and ``x[k:k + half]``, for
        ``half <= k <= n - half``; NaN elsewhere.

    Raises
    ------
    ValueError
        If ``half < 2`` or ``floor`` is negative or not finite.
    """
    if half < 2:
        raise ValueError(f"half must be >= 2, got {half!r}")
    if not (math.isfinite(floor) and floor >= 0):
        raise ValueError(f"floor must be finite and >= 0, got {floor!r}")
    v = np.asarray(x, dtype=np.float64).ravel()
    out = np.full(v.size, np.nan)
    if v.size < 2 * half:
        return out
    ok = np.isfinite(v)
    sd = window_std(np.where(ok, v, 0.0), half)  # sd[i]: x[i:i + half]
    bad = np.concatenate(([0], np.cumsum(~ok)))
    k = np.arange(half, v.size - half + 1)
    eps = max(floor, 1e-12)
    left = np.maximum(sd[k - half], eps)
    right = np.maximum(sd[k], eps)
    nbad = bad[k + half] - bad[k - half]
    out[k] = np.where(nbad == 0, np.abs(np.log(right / left)), np.nan)
    return out


class MeanShiftDetector:
    """Alternative search: two-sample mean shift over a sliding window (a change-point scan).

    For the window of ``L = 2 h + 1`` samples ending at ``n``, the output is
    ``|mean(newest h) - mean(oldest h)|`` (the centre sample is in neither half), the
    classical two-window statistic of a change-point search.  A step of ``s`` kg at the
    centre gives ``s`` (gain 1; the DFT detector's gain is about ``1 / pi``), and a gait
    swing whose period divides ``h`` gives nothing.  Same interface, delay and warm-up as
    :class:`SlidingDftMagnitude`, so the segmenter can use either search with the same
    cost.

    Parameters
    ----------
    window : int
        Odd window length ``L >= 3`` in samples.

    Raises
    ------
    ValueError
        If ``window`` is not an odd integer >= 3.
    """

    def __init__(self, window: int) -> None:
        if (isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 3
                or window % 2 == 0):
            raise ValueError(f"window must be an odd integer >= 3, got {window!r}")
        self.window = int(window)
        self._h = (self.window - 1) // 2
        self._sum = BlockWindowSum(self._h)
        self.reset()

    @property
    def delay(self) -> int:
        """Samples between the window end and its centre, ``(L - 1) // 2``."""
        return self._h

    @property
    def step_gain(self) -> float:
        """Peak output per kg of an ideal step at the window centre."""
        return 1.0

    def reset(self) -> None:
        """Forget all past samples; the next ``L - 1`` outputs are NaN (warm-up)."""
        self._sum.reset()
        self._recent = np.zeros(0)  # sums of h ending at the last h + 1 samples

    @property
    def block(self) -> int:
        """Samples per summation block: :meth:`jump` goes to a multiple of it."""
        return self._sum.block

    def jump(self, count: int) -> None:
        """As :meth:`SlidingDftMagnitude.jump`: the first ``L`` outputs after it are to be dropped."""
        if count % self.block:
            raise ValueError(f"count must be a multiple of {self.block}, got {count}")
        self.reset()
        self._sum.count = count

    def update(self, x_chunk: np.ndarray) -> np.ndarray:
        """Feed samples, get the detector values (NaN in warm-up), shape as input."""
        h = self._h
        seen = self._sum.count
        new = self._sum.update(np.asarray(x_chunk, dtype=np.float64).ravel())
        ext = np.concatenate((self._recent, new))
        # the oldest half of the window ending at n is the sum of h ending at n - h - 1
        n0 = self._recent.size
        idx = n0 + np.arange(new.size) - h - 1
        old = ext[np.maximum(idx, 0)]
        self._recent = ext[-(h + 1):].copy()
        s = seen + np.arange(new.size)
        return np.where(s >= self.window - 1, np.abs(new - old) / h, np.nan)

    def push(self, v: float) -> float:
        """Feed one finite sample; give the mean shift for the window ending here."""
        return float(self.update(np.array([v]))[0])
