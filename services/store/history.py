"""What a farmer needs from one animal's weight history: clean trajectory, daily weight, alerts.

The per-pass weights that reach the store are noisy and, on a real walk-over scale, often plain
wrong: 0 kg (the animal was read but not weighed), about twice the weight (two animals on the
platform), a fraction of it (a partial pass), or another animal's weight under this tag. The core
here is a Kalman filter with an impulse-noise outlier model, in the spirit of kfino (Cloez,
Sanchez et al., arXiv:2208.00961, R package ``kfino``): each pass is, with probability ``p_ok``,
the animal's weight plus Gaussian noise, and otherwise a draw from a broad uniform distribution
over the plausible range. It is not a port of kfino: kfino keeps a truncated mixture of
Gaussians and fits its parameters by maximum likelihood; here each step collapses the
two-component posterior to one Gaussian (assumed-density filtering), a Rauch-Tung-Striebel pass
smooths it, the start level is picked by likelihood among the first passes, and ``p_ok`` (and,
optionally, the observation variance) is re-estimated by a few expectation-maximisation rounds.

All functions are pure numpy; times are seconds (float) since the epoch unless said otherwise,
weights are kg. The thesis (chapters 4-7) specifies the per-pass weight, not the history; this
module starts where it stops.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = [
    "ABSOLUTE_MIN_KG",
    "Alert",
    "DailyWeight",
    "HistoryParams",
    "HistoryResult",
    "HistoryState",
    "HistoryUpdate",
    "daily_weights",
    "filter_history",
    "trend_kg_per_day",
    "update_history",
    "weight_loss_alerts",
]

_DAY_S = 86400.0
FLAG_OK = "ok"
FLAG_OUTLIER = "outlier"
_FLAG_DTYPE = "<U7"
#: No pass below this is ever plausible, whatever the settings, kg: no animal on a walk-over
#: scale weighs under 1 kg, and scales report fractions of a kg when nothing is on them.
ABSOLUTE_MIN_KG = 1.0


@dataclass(frozen=True)
class HistoryParams:
    """Settings of :func:`filter_history`, validated at construction.

    Scale-dependent settings default to fractions of the animal's own robust weight level (the
    median of its plausible passes), so the same defaults serve a 40 kg lamb and a 650 kg cow.
    Every fraction has an absolute ``*_kg`` override that wins when given.

    Parameters
    ----------
    p_ok : float
        Prior probability, in (0, 1), that a plausible pass is the animal (kfino's ``pp``).
        It is the starting value of the EM re-estimation when ``em_iterations > 0``.
    obs_sd_fraction, obs_sd_kg : float, float or None
        Standard deviation of a good pass around the true weight, as a fraction of the level,
        or in kg. Starting value of the EM re-estimation.
    level_sd_fraction, level_sd_kg : float, float or None
        Random-walk standard deviation of the weight level per square-root day, as a fraction of
        the level per sqrt(day), or in kg per sqrt(day).
    trend : bool
        If True, the state is (level, trend) — a local linear trend — and the trend itself is a
        random walk with ``trend_sd_fraction`` (fraction of the level per day per sqrt(day)).
        If False (default), the level is a random walk only.
    trend_sd_fraction : float
        See ``trend``.
    min_kg, max_kg : float or None
        Hard plausible range. A pass outside ``[min_kg, max_kg]`` is an outlier with
        probability 1 and does not update the filter (0 kg always is: ``min_kg`` is raised to
        :data:`ABSOLUTE_MIN_KG` if below); the uniform outlier density is
        ``1 / (max_kg - min_kg)``. ``None`` derives the bound from the level:
        ``min_fraction * level`` and ``max_fraction * level``.
    min_fraction, max_fraction : float
        See ``min_kg``, ``max_kg``. ``0 < min_fraction < 1 < max_fraction``.
    init_passes : int
        The filter starts from the first ``init_passes`` plausible passes, never from the first
        pass alone (as likely as any other to be a double or a partial): from their median, or
        from one of their values when that explains the whole history better (higher
        likelihood), as when another animal was read under this tag in the first days.
    init_sd_fraction, init_sd_kg : float, float or None
        Standard deviation of that starting value, as a fraction of the level, or in kg.
    outlier_threshold : float
        A pass is flagged ``outlier`` when its outlier probability exceeds this, in (0, 1).
    em_iterations : int
        Rounds re-estimating ``p_ok`` (and, if ``em_obs_sd``, the observation variance) from the
        smoothed residuals; 0 keeps the given values.
    em_obs_sd : bool
        Also re-estimate the observation sd. Off by default: the fixed ``obs_sd_fraction`` is
        conservative and was as accurate on the synthetic tests, and on real walk-over data a
        second animal read under the same tag (kfino ``merinos2``) makes the residuals bimodal,
        so the estimate depends on which animal the start picked.
    min_obs_sd_fraction : float
        Floor on the re-estimated observation sd, as a fraction of the level, so EM cannot
        collapse the noise model onto a few identical passes.

    """

    p_ok: float = 0.7
    obs_sd_fraction: float = 0.03
    obs_sd_kg: float | None = None
    level_sd_fraction: float = 0.01
    level_sd_kg: float | None = None
    trend: bool = False
    trend_sd_fraction: float = 0.0005
    min_kg: float | None = None
    max_kg: float | None = None
    min_fraction: float = 0.35
    max_fraction: float = 2.5
    init_passes: int = 15
    init_sd_fraction: float = 0.1
    init_sd_kg: float | None = None
    outlier_threshold: float = 0.5
    em_iterations: int = 3
    em_obs_sd: bool = False
    min_obs_sd_fraction: float = 0.01

    def __post_init__(self) -> None:
        def _positive(name: str, value: float | None) -> None:
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"HistoryParams.{name} must be finite and > 0, got {value!r}")

        for name in ("p_ok", "outlier_threshold"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"HistoryParams.{name} must be in (0, 1), got {value!r}")
        for name in (
            "obs_sd_fraction",
            "obs_sd_kg",
            "level_sd_fraction",
            "level_sd_kg",
            "trend_sd_fraction",
            "min_kg",
            "max_kg",
            "init_sd_fraction",
            "init_sd_kg",
            "min_obs_sd_fraction",
        ):
            _positive(name, getattr(self, name))
        if not 0.0 < self.min_fraction < 1.0 < self.max_fraction:
            raise ValueError(
                "HistoryParams needs 0 < min_fraction < 1 < max_fraction, got "
                f"min_fraction={self.min_fraction!r}, max_fraction={self.max_fraction!r}"
            )
        if self.min_kg is not None and self.max_kg is not None and self.min_kg >= self.max_kg:
            raise ValueError(f"HistoryParams.min_kg ({self.min_kg!r}) must be < max_kg ({self.max_kg!r})")
        if self.init_passes < 1:
            raise ValueError(f"HistoryParams.init_passes must be >= 1, got {self.init_passes!r}")
        if self.em_iterations < 0:
            raise ValueError(f"HistoryParams.em_iterations must be >= 0, got {self.em_iterations!r}")


@dataclass(frozen=True)
class HistoryResult:
    """Per-pass output of :func:`filter_history`; every array has shape ``(n,)``, input order.

    Attributes
    ----------
    filtered_kg, filtered_sd_kg : ndarray
        Causal estimate of the weight level just after the pass (what a live system knows then)
        and its standard deviation, kg. NaN before the first plausible pass.
    smoothed_kg, smoothed_sd_kg : ndarray
        Two-sided estimate of the level at the pass, using all passes, and its sd, kg. This is the
        trajectory to show and to derive daily weights from.
    outlier_prob : ndarray
        Probability, given the smoothed level, that the pass is not the animal's weight; 1 for
        passes outside the plausible range or not finite.
    flags : ndarray of str
        ``"ok"`` or ``"outlier"`` (``outlier_prob > outlier_threshold``).
    implausible : ndarray of bool
        Passes outside ``[min_kg, max_kg]`` or not finite (all zeros among them).
    min_kg, max_kg : float
        Plausible range used.
    p_ok, obs_sd_kg : float
        Share of good passes and observation sd after the EM rounds.
    level_kg : float
        Robust level the scale-dependent defaults were derived from (median of the plausible
        passes; before the range is known, of the passes of at least ``ABSOLUTE_MIN_KG``).
    state : HistoryState or None
        Causal filter state after the last pass, with the fitted model, to continue live with
        :func:`update_history`; None when no pass was plausible.

    """

    filtered_kg: np.ndarray
    filtered_sd_kg: np.ndarray
    smoothed_kg: np.ndarray
    smoothed_sd_kg: np.ndarray
    outlier_prob: np.ndarray
    flags: np.ndarray
    implausible: np.ndarray
    min_kg: float
    max_kg: float
    p_ok: float
    obs_sd_kg: float
    level_kg: float
    state: HistoryState | None = None

    @property
    def is_outlier(self) -> np.ndarray:
        """Boolean mask of flagged passes, shape ``(n,)``."""
        return self.flags == FLAG_OUTLIER


@dataclass(frozen=True)
class HistoryState:
    """Causal filter state of one animal after its latest pass, and the model it runs with.

    A value (streaming state is a value): :func:`update_history` takes one and returns the next.
    Obtain the first from ``filter_history(...).state``, which carries the start and ``p_ok``
    fitted on the history so far.

    Attributes
    ----------
    t_s : float
        Time of the latest pass, seconds since the epoch.
    mean : tuple of float
        State mean: ``(level_kg,)``, or ``(level_kg, trend_kg_per_day)`` with the trend model.
    cov : tuple of tuple of float
        State covariance, kg^2 (and kg^2/day, kg^2/day^2 for the trend terms).
    q_level_kg2_per_day, q_trend_kg2_per_day3 : float
        Process noise of the level and of the trend.
    r_kg2 : float
        Observation variance of a good pass.
    p_ok : float
        Probability that a plausible pass is the animal.
    min_kg, max_kg : float
        Plausible range; the uniform outlier density is ``1 / (max_kg - min_kg)``.
    outlier_threshold : float
        Flag threshold on the outlier probability.
    """

    t_s: float
    mean: tuple[float, ...]
    cov: tuple[tuple[float, ...], ...]
    q_level_kg2_per_day: float
    q_trend_kg2_per_day3: float
    r_kg2: float
    p_ok: float
    min_kg: float
    max_kg: float
    outlier_threshold: float

    @property
    def level_kg(self) -> float:
        """Current causal estimate of the weight, kg."""
        return self.mean[0]

    @property
    def level_sd_kg(self) -> float:
        """Its standard deviation, kg."""
        return math.sqrt(self.cov[0][0])


@dataclass(frozen=True)
class HistoryUpdate:
    """Causal verdict on new passes from :func:`update_history`; arrays of shape ``(n,)``.

    Attributes
    ----------
    filtered_kg, filtered_sd_kg : ndarray
        Level estimate just after each pass and its sd, kg.
    outlier_prob : ndarray
        Probability that the pass is not the animal, from the passes before it only.
    flags : ndarray of str
        ``"ok"`` or ``"outlier"``.
    """

    filtered_kg: np.ndarray
    filtered_sd_kg: np.ndarray
    outlier_prob: np.ndarray
    flags: np.ndarray


class _Model(NamedTuple):
    """Resolved, scale-dependent model of one animal (all in kg and days)."""

    dim: int
    q_level: float  # kg^2 per day
    q_trend: float  # (kg/day)^2 per day
    r: float  # kg^2
    p_ok: float
    u_density: float  # 1/kg
    init_sd: float  # kg
    init_trend_sd: float  # kg/day


class _FilterPass(NamedTuple):
    """One directional pass over the sorted passes: prior and posterior at each pass."""

    m_prior: np.ndarray  # (n, dim)
    p_prior: np.ndarray  # (n, dim, dim)
    m_post: np.ndarray
    p_post: np.ndarray
    log_lik: float  # log marginal likelihood of the plausible passes


def _transition(dim: int, dt_days: float, model: _Model) -> tuple[np.ndarray, np.ndarray]:
    """State transition and process noise over ``dt_days`` (integrated random walks)."""
    if dim == 1:
        return np.ones((1, 1)), np.array([[model.q_level * dt_days]])
    f = np.array([[1.0, dt_days], [0.0, 1.0]])
    # Local linear trend in continuous time: white noise on the level and on the trend; the
    # trend noise integrates into the level (cubic term) — the usual discretisation.
    qt = model.q_trend
    q = np.array(
        [
            [model.q_level * dt_days + qt * dt_days**3 / 3.0, qt * dt_days**2 / 2.0],
            [qt * dt_days**2 / 2.0, qt * dt_days],
        ]
    )
    return f, q


def _step(
    m: np.ndarray, p: np.ndarray, dt_days: float, y: float, plausible: bool, model: _Model
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """One pass of the filter: prior, collapsed posterior, ok-probability and evidence.

    At a plausible pass the exact posterior is a two-component mixture: the Kalman update (the
    pass is the animal, weight ``w``) and the unchanged prior (it is an outlier, weight
    ``1 - w``), with ``w = p N(y; m, S) / (p N(y; m, S) + (1 - p) u)``. It is collapsed to the
    Gaussian of equal mean and covariance, which keeps the filter linear in cost and inflates the
    variance when the filter cannot tell, so it recovers quickly after a true change. An
    implausible pass leaves the prior unchanged (``w = 0``, evidence NaN).
    """
    f, q = _transition(model.dim, max(dt_days, 0.0), model)
    m_pr = f @ m
    p_pr = f @ p @ f.T + q
    if not plausible:
        return m_pr, p_pr, m_pr, p_pr, 0.0, math.nan
    s = p_pr[0, 0] + model.r
    innov = y - m_pr[0]
    lik_ok = math.exp(-0.5 * innov * innov / s) / math.sqrt(2.0 * math.pi * s)
    num = model.p_ok * lik_ok
    evidence = num + (1.0 - model.p_ok) * model.u_density
    w = num / evidence
    gain = p_pr[:, 0] / s
    m_ok = m_pr + gain * innov
    p_ok = p_pr - np.outer(gain, gain) * s
    d = m_ok - m_pr
    m_new = m_pr + w * d
    p_new = w * p_ok + (1.0 - w) * p_pr + w * (1.0 - w) * np.outer(d, d)
    return m_pr, p_pr, m_new, p_new, w, evidence


def _run_filter(
    t_days: np.ndarray, y: np.ndarray, plausible: np.ndarray, m0: np.ndarray, model: _Model
) -> _FilterPass:
    """Assumed-density Kalman filter with the impulse-outlier observation model (see _step)."""
    n = y.size
    dim = model.dim
    m_prior = np.empty((n, dim))
    p_prior = np.empty((n, dim, dim))
    m_post = np.empty((n, dim))
    p_post = np.empty((n, dim, dim))
    m = m0.copy()
    p = np.diag([model.init_sd**2, model.init_trend_sd**2][:dim])
    t_last = t_days[0] if n else 0.0
    log_lik = 0.0
    for k in range(n):
        m_prior[k], p_prior[k], m, p, w, evidence = _step(
            m, p, t_days[k] - t_last, y[k], bool(plausible[k]), model
        )
        t_last = t_days[k]
        if plausible[k]:
            log_lik += math.log(evidence)
        m_post[k] = m
        p_post[k] = p
    return _FilterPass(m_prior, p_prior, m_post, p_post, log_lik)


def _rts_smooth(t_days: np.ndarray, fwd: _FilterPass, model: _Model) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel smoother over the collapsed forward filter, shapes (n, d), (n, d, d).

    Smoothing the one forward pass (rather than fusing it with an independent backward filter)
    keeps the smoothed trajectory on the hypothesis the forward filter holds: when two animals
    share a tag, a backward filter may lock onto the other one, and the fusion of the two would
    sit between them and call every pass an outlier.
    """
    n = t_days.size
    m_s = fwd.m_post.copy()
    p_s = fwd.p_post.copy()
    for k in range(n - 2, -1, -1):
        f, _ = _transition(model.dim, max(t_days[k + 1] - t_days[k], 0.0), model)
        gain = fwd.p_post[k] @ f.T @ np.linalg.inv(fwd.p_prior[k + 1])
        m_s[k] = fwd.m_post[k] + gain @ (m_s[k + 1] - fwd.m_prior[k + 1])
        p_s[k] = fwd.p_post[k] + gain @ (p_s[k + 1] - fwd.p_prior[k + 1]) @ gain.T
    return m_s, p_s


def _start_candidates(y: np.ndarray, plausible: np.ndarray, n_init: int, tol: float) -> list[float]:
    """Candidate start levels of the filter, kg.

    The median of the first ``n_init`` plausible passes, then each distinct value among them
    (values closer than ``tol`` kg to a candidate add nothing).
    """
    first = y[plausible][:n_init]
    candidates = [float(np.median(first))]
    for v in np.sort(first):
        if all(abs(v - c) > tol for c in candidates):
            candidates.append(float(v))
    return candidates


def _ok_probability(y: np.ndarray, mean: np.ndarray, var: np.ndarray, model: _Model) -> np.ndarray:
    """Posterior probability that each pass is the animal, given a Gaussian level estimate."""
    s = var + model.r
    lik_ok = np.exp(-0.5 * (y - mean) ** 2 / s) / np.sqrt(2.0 * np.pi * s)
    num = model.p_ok * lik_ok
    return num / (num + (1.0 - model.p_ok) * model.u_density)


def filter_history(
    t_s: Sequence[float] | np.ndarray,
    weight_kg: Sequence[float] | np.ndarray,
    params: HistoryParams = HistoryParams(),  # noqa: B008 - frozen, immutable default
) -> HistoryResult:
    """Filter one animal's per-pass weights: outlier flags and a smoothed trajectory.

    Parameters
    ----------
    t_s : array_like of float, shape (n,)
        Time of each pass, seconds (since the epoch or any fixed origin). Need not be sorted:
        passes are processed in time order (stable for ties) and results are in input order.
    weight_kg : array_like of float, shape (n,)
        Weight the scale reported for each pass, kg. 0, negative and non-finite values are
        accepted and flagged as outliers.
    params : HistoryParams
        Model settings.

    Returns
    -------
    HistoryResult
        Per-pass filtered and smoothed weight with sd, outlier probability and flag.

    Raises
    ------
    ValueError
        If ``t_s`` and ``weight_kg`` differ in shape, are not 1-D, or ``t_s`` is not finite;
        or if a given ``min_kg`` / ``max_kg`` and a derived bound leave an empty range.

    Notes
    -----
    Model, in days and kg: level ``x`` a random walk (variance ``q`` per day; optionally plus a
    random-walk trend); a pass ``y = x + e``, ``e ~ N(0, r)`` with probability ``p_ok``, else
    ``y ~ U[min_kg, max_kg]``. The forward filter collapses each two-component posterior to one
    Gaussian; a Rauch-Tung-Striebel pass over it gives the smoothed trajectory, and the outlier
    probability of a pass is its posterior class probability given the smoothed level (which
    includes the pass itself with its own, small, weight). The start level is chosen by maximum
    likelihood among the median and the distinct values of the first ``init_passes`` plausible
    passes. EM rounds then set ``p_ok`` to the mean ok-probability (and optionally ``r`` to the
    weighted mean squared residual), the kfino parameters ``pp`` and ``sigma2``.

    References
    ----------
    B. Cloez, I. Sanchez et al., "Kalman filter with impulse noised outliers: a robust sequential
    algorithm to filter data with a large number of outliers", arXiv:2208.00961 (kfino).

    """
    t = np.asarray(t_s, dtype=float)
    y_in = np.asarray(weight_kg, dtype=float)
    if t.ndim != 1 or y_in.shape != t.shape:
        raise ValueError(
            f"t_s and weight_kg must be 1-D of equal length, got shapes {t.shape} and {y_in.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise ValueError("t_s must be finite")
    n = t.size
    order = np.argsort(t, kind="stable")
    y = y_in[order]
    t_days = (t[order] - (t[order[0]] if n else 0.0)) / _DAY_S

    finite_pos = np.isfinite(y) & (y >= ABSOLUTE_MIN_KG)
    level = float(np.median(y[finite_pos])) if finite_pos.any() else math.nan
    min_kg = params.min_kg if params.min_kg is not None else params.min_fraction * level
    min_kg = max(min_kg, ABSOLUTE_MIN_KG)
    max_kg = params.max_kg if params.max_kg is not None else params.max_fraction * level
    if math.isfinite(min_kg) and math.isfinite(max_kg) and min_kg >= max_kg:
        raise ValueError(f"plausible range is empty: min_kg={min_kg!r} >= max_kg={max_kg!r}")
    with np.errstate(invalid="ignore"):
        plausible = np.isfinite(y) & (y >= min_kg) & (y <= max_kg)

    nan_out = np.full(n, math.nan)
    if not plausible.any():
        return _unsort(
            order,
            HistoryResult(
                filtered_kg=nan_out,
                filtered_sd_kg=nan_out.copy(),
                smoothed_kg=nan_out.copy(),
                smoothed_sd_kg=nan_out.copy(),
                outlier_prob=np.ones(n),
                flags=np.full(n, FLAG_OUTLIER, dtype=_FLAG_DTYPE),
                implausible=~plausible,
                min_kg=float(min_kg),
                max_kg=float(max_kg),
                p_ok=params.p_ok,
                obs_sd_kg=math.nan,
                level_kg=level,
            ),
        )
    # Scale from the plausible passes only: a herd of doubles must not set the scale.
    level = float(np.median(y[plausible]))
    obs_sd = params.obs_sd_kg if params.obs_sd_kg is not None else params.obs_sd_fraction * level
    level_sd = params.level_sd_kg if params.level_sd_kg is not None else params.level_sd_fraction * level
    dim = 2 if params.trend else 1
    model = _Model(
        dim=dim,
        q_level=level_sd**2,
        q_trend=(params.trend_sd_fraction * level) ** 2,
        r=obs_sd**2,
        p_ok=params.p_ok,
        u_density=1.0 / (max_kg - min_kg),
        init_sd=params.init_sd_kg if params.init_sd_kg is not None else params.init_sd_fraction * level,
        # A generous trend prior: up to ~1 % of the level per day either way.
        init_trend_sd=0.01 * level,
    )
    r_floor = (params.min_obs_sd_fraction * level) ** 2

    # Start by maximum likelihood among the first passes (kfino also fits its start, m0, by
    # likelihood): the median of the first passes is the first candidate, but when a second
    # animal is read under this tag early on, the start that follows the animal seen most
    # often over the whole history explains far more passes and wins.
    starts = []
    for c in _start_candidates(y, plausible, params.init_passes, tol=model.init_sd / 4.0):
        m0 = np.zeros(dim)
        m0[0] = c
        starts.append((_run_filter(t_days, y, plausible, m0, model).log_lik, m0))
    # max() keeps the first of equal likelihoods: the median start on a tie.
    m0 = max(starts, key=lambda s: s[0])[1]
    for iteration in range(params.em_iterations + 1):
        fwd = _run_filter(t_days, y, plausible, m0, model)
        m_s, p_s = _rts_smooth(t_days, fwd, model)
        w_ok = np.where(plausible, _ok_probability(y, m_s[:, 0], p_s[:, 0, 0], model), 0.0)
        if iteration == params.em_iterations:
            break
        wp = w_ok[plausible]
        resid2 = (y[plausible] - m_s[plausible, 0]) ** 2 + p_s[plausible, 0, 0]
        p_new = float(np.clip(np.mean(wp), 0.05, 0.99))
        r_new = float(np.sum(wp * resid2) / max(np.sum(wp), 1e-12))
        model = model._replace(p_ok=p_new, r=max(r_new, r_floor) if params.em_obs_sd else model.r)

    outlier_prob = 1.0 - w_ok
    flags = np.where(outlier_prob > params.outlier_threshold, FLAG_OUTLIER, FLAG_OK).astype(_FLAG_DTYPE)
    # Before the first plausible pass the forward filter only knows its start prior.
    first = int(np.argmax(plausible))
    filtered = fwd.m_post[:, 0].copy()
    filtered_sd = np.sqrt(fwd.p_post[:, 0, 0])
    filtered[:first] = math.nan
    filtered_sd[:first] = math.nan
    return _unsort(
        order,
        HistoryResult(
            filtered_kg=filtered,
            filtered_sd_kg=filtered_sd,
            smoothed_kg=m_s[:, 0],
            smoothed_sd_kg=np.sqrt(p_s[:, 0, 0]),
            outlier_prob=outlier_prob,
            flags=flags,
            implausible=~plausible,
            min_kg=float(min_kg),
            max_kg=float(max_kg),
            p_ok=model.p_ok,
            obs_sd_kg=math.sqrt(model.r),
            level_kg=level,
            state=HistoryState(
                t_s=float(t[order[-1]]),
                mean=tuple(float(v) for v in fwd.m_post[-1]),
                cov=tuple(tuple(float(v) for v in row) for row in fwd.p_post[-1]),
                q_level_kg2_per_day=model.q_level,
                q_trend_kg2_per_day3=model.q_trend,
                r_kg2=model.r,
                p_ok=model.p_ok,
                min_kg=float(min_kg),
                max_kg=float(max_kg),
                outlier_threshold=params.outlier_threshold,
            ),
        ),
    )


def update_history(
    state: HistoryState,
    t_s: float | Sequence[float] | np.ndarray,
    weight_kg: float | Sequence[float] | np.ndarray,
) -> tuple[HistoryUpdate, HistoryState]:
    """Run the causal filter on new passes from ``state``: live flags without a refit.

    Each pass is judged from the passes before it only (the forward filter of
    :func:`filter_history`, same model, same step), so a live system can flag a double or a zero
    the moment it arrives; the smoothed trajectory and the fitted ``p_ok`` improve when
    :func:`filter_history` is re-run on the whole history (e.g. nightly). Feeding passes in
    chunks of any size gives the same result as one call with all of them.

    Parameters
    ----------
    state : HistoryState
        State after the previous pass (``filter_history(...).state`` or a previous return).
    t_s : float or array_like of float, shape (n,)
        Times of the new passes, seconds since the epoch, non-decreasing and not before
        ``state.t_s``.
    weight_kg : float or array_like of float, shape (n,)
        Their weights, kg; 0, implausible and non-finite values are outliers.

    Returns
    -------
    update : HistoryUpdate
        Per new pass: filtered weight, sd, outlier probability, flag.
    state : HistoryState
        State after the last new pass (``state`` itself when there are none).

    Raises
    ------
    ValueError
        On shape mismatch, non-finite times, or times going backwards.
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    y = np.atleast_1d(np.asarray(weight_kg, dtype=float))
    if t.ndim != 1 or y.shape != t.shape:
        raise ValueError(
            f"t_s and weight_kg must be scalars or 1-D of equal length, got {t.shape}, {y.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise ValueError("t_s must be finite")
    if t.size and (t[0] < state.t_s or np.any(np.diff(t) < 0)):
        raise ValueError(
            f"passes must come in time order after the state's last pass (t_s={state.t_s!r}); "
            "re-run filter_history to insert a late pass"
        )
    model = _Model(
        dim=len(state.mean),
        q_level=state.q_level_kg2_per_day,
        q_trend=state.q_trend_kg2_per_day3,
        r=state.r_kg2,
        p_ok=state.p_ok,
        u_density=1.0 / (state.max_kg - state.min_kg),
        init_sd=math.nan,
        init_trend_sd=math.nan,
    )
    m = np.array(state.mean)
    p = np.array(state.cov)
    n = t.size
    filtered = np.empty(n)
    filtered_sd = np.empty(n)
    w_ok = np.empty(n)
    t_last = state.t_s
    for k in range(n):
        plausible = bool(np.isfinite(y[k]) and state.min_kg <= y[k] <= state.max_kg)
        _, _, m, p, w_ok[k], _ = _step(m, p, (t[k] - t_last) / _DAY_S, y[k], plausible, model)
        t_last = t[k]
        filtered[k] = m[0]
        filtered_sd[k] = math.sqrt(p[0, 0])
    outlier_prob = 1.0 - w_ok
    flags = np.where(outlier_prob > state.outlier_threshold, FLAG_OUTLIER, FLAG_OK).astype(_FLAG_DTYPE)
    new_state = dataclasses.replace(
        state,
        t_s=float(t_last),
        mean=tuple(float(v) for v in m),
        cov=tuple(tuple(float(v) for v in row) for row in p),
    )
    return HistoryUpdate(filtered, filtered_sd, outlier_prob, flags), new_state


def _unsort(order: np.ndarray, res: HistoryResult) -> HistoryResult:
    """Put per-pass arrays computed in time order back into input order."""
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    fields = (
        "filtered_kg",
        "filtered_sd_kg",
        "smoothed_kg",
        "smoothed_sd_kg",
        "outlier_prob",
        "flags",
        "implausible",
    )
    return HistoryResult(
        **{f: getattr(res, f)[inv] for f in fields},
        min_kg=res.min_kg,
        max_kg=res.max_kg,
        p_ok=res.p_ok,
        obs_sd_kg=res.obs_sd_kg,
        level_kg=res.level_kg,
        state=res.state,
    )


class DailyWeight(NamedTuple):
    """Robust weight of one day: unpacks as ``(day, robust_kg, n_passes)``."""

    day: _dt.date
    robust_kg: float
    n_passes: int


@dataclass(frozen=True)
class Alert:
    """A weight loss larger than allowed within the window ending on ``end_day``.

    Attributes
    ----------
    start_day, end_day : datetime.date or float
        Window the loss was measured over (same type as the ``days`` given).
    start_kg, end_kg : float
        Robust-line weight at the start and end of the window, kg.
    loss_fraction : float
        ``(start_kg - end_kg) / start_kg``.

    """

    start_day: _dt.date | float
    end_day: _dt.date | float
    start_kg: float
    end_kg: float
    loss_fraction: float

    @property
    def loss_kg(self) -> float:
        """Weight lost over the window, kg."""
        return self.start_kg - self.end_kg


def _huber_location(x: np.ndarray, k: float = 1.345, iterations: int = 50) -> float:
    """Huber M-estimate of location with MAD scale (iteratively reweighted mean)."""
    mu = float(np.median(x))
    scale = 1.4826 * float(np.median(np.abs(x - mu)))
    if scale == 0.0:
        return mu
    for _ in range(iterations):
        z = np.abs(x - mu) / scale
        w = np.minimum(1.0, k / np.maximum(z, 1e-12))
        new = float(np.sum(w * x) / np.sum(w))
        if abs(new - mu) < 1e-9 * max(1.0, abs(mu)):
            return new
        mu = new
    return mu


def daily_weights(
    t_s: Sequence[float] | np.ndarray,
    weight_kg: Sequence[float] | np.ndarray,
    flags: Sequence[str] | np.ndarray,
    tz_offset_s: float = 0,
    method: str = "median",
) -> list[DailyWeight]:
    """Robust weight per calendar day from that day's accepted passes.

    Parameters
    ----------
    t_s : array_like of float, shape (n,)
        Pass times, seconds since the epoch (UTC).
    weight_kg : array_like of float, shape (n,)
        Pass weights, kg.
    flags : array_like of str, shape (n,)
        ``HistoryResult.flags``; only ``"ok"`` passes count.
    tz_offset_s : float
        Offset of the farm's local time from UTC, seconds (e.g. 3600 for CET), so that a day is
        the farm's day, not UTC's.
    method : {"median", "huber"}
        Robust location of the day's passes: the median, or a Huber M-estimate (k = 1.345, MAD
        scale), which is more efficient when the day has many good passes.

    Returns
    -------
    list of DailyWeight
        One ``(day, robust_kg, n_passes)`` per day with at least one accepted pass, by day.

    Raises
    ------
    ValueError
        On shape mismatch, a flag other than ``"ok"`` / ``"outlier"``, or an unknown ``method``.

    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(weight_kg, dtype=float)
    f = np.asarray(flags)
    if not (t.ndim == 1 and y.shape == t.shape and f.shape == t.shape):
        raise ValueError(
            f"t_s, weight_kg and flags must be 1-D of equal length, got {t.shape}, {y.shape}, {f.shape}"
        )
    if method not in ("median", "huber"):
        raise ValueError(f"method must be 'median' or 'huber', got {method!r}")
    unknown = set(f.tolist()) - {FLAG_OK, FLAG_OUTLIER}
    if unknown:
        raise ValueError(
            f"flags must be {FLAG_OK!r} or {FLAG_OUTLIER!r} (HistoryResult.flags), "
            f"got {sorted(map(repr, unknown))[:3]}"
        )
    ok = (f == FLAG_OK) & np.isfinite(y) & np.isfinite(t)
    day_index = np.floor((t[ok] + tz_offset_s) / _DAY_S).astype(np.int64)
    yk = y[ok]
    out: list[DailyWeight] = []
    epoch = _dt.date(1970, 1, 1)
    for d in np.unique(day_index):
        vals = yk[day_index == d]
        kg = float(np.median(vals)) if method == "median" else _huber_location(vals)
        out.append(DailyWeight(epoch + _dt.timedelta(days=int(d)), kg, int(vals.size)))
    return out


def _day_numbers(days: Sequence[_dt.date | float] | np.ndarray) -> np.ndarray:
    """Days as float day numbers (``date`` -> proleptic ordinal)."""
    return np.array([d.toordinal() if isinstance(d, _dt.date) else float(d) for d in days], dtype=float)


def _theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Theil-Sen line: median pairwise slope, intercept median(y - slope x). Needs >= 2 x."""
    i, j = np.triu_indices(x.size, k=1)
    dx = x[j] - x[i]
    keep = dx != 0
    slope = float(np.median((y[j] - y[i])[keep] / dx[keep]))
    return slope, float(np.median(y - slope * x))


def trend_kg_per_day(
    days: Sequence[_dt.date | float] | np.ndarray,
    kg: Sequence[float] | np.ndarray,
    window_days: float = 7,
    min_days: int = 3,
) -> float:
    """Robust weight trend over the last ``window_days``, kg/day.

    Parameters
    ----------
    days : sequence of datetime.date or float, shape (n,)
        Days of the daily weights (e.g. ``[d.day for d in daily_weights(...)]``).
    kg : array_like of float, shape (n,)
        Daily weights, kg.
    window_days : float
        Window length, days; the window is ``(last_day - window_days, last_day]``.
    min_days : int
        Fewest days with a weight the window must hold (>= 2).

    Returns
    -------
    float
        Theil-Sen slope of the daily weights in the window, kg/day; NaN if the window holds fewer
        than ``min_days`` days.

    Raises
    ------
    ValueError
        On shape mismatch, ``window_days <= 0`` or ``min_days < 2``.

    """
    x = _day_numbers(days)
    y = np.asarray(kg, dtype=float)
    if y.shape != x.shape:
        raise ValueError(f"days and kg must have equal length, got {x.shape} and {y.shape}")
    if not window_days > 0:
        raise ValueError(f"window_days must be > 0, got {window_days!r}")
    if min_days < 2:
        raise ValueError(f"min_days must be >= 2, got {min_days!r}")
    if x.size == 0:
        return math.nan
    sel = (x > x.max() - window_days) & np.isfinite(y)
    if np.count_nonzero(sel) < min_days:
        return math.nan
    return _theil_sen(x[sel], y[sel])[0]


def weight_loss_alerts(
    days: Sequence[_dt.date | float] | np.ndarray,
    kg: Sequence[float] | np.ndarray,
    window_days: float = 7,
    max_loss_fraction: float = 0.05,
    min_days: int = 4,
) -> list[Alert]:
    """Windows in which the robust weight line fell by more than ``max_loss_fraction``.

    For each day ``d`` with a weight, the Theil-Sen line through the daily weights in
    ``[d - window_days, d]`` is evaluated at the first and the last day of the window that have
    a weight (which must be at least ``window_days / 2`` apart); the relative drop is the loss.
    A robust line, not two single days, so one bad day (a full rumen, a mis-weighed day) neither
    raises nor hides an alert. Alerting windows that overlap form one episode, reported once,
    by its window with the largest loss.

    Parameters
    ----------
    days : sequence of datetime.date or float, shape (n,)
        Days of the daily weights, increasing.
    kg : array_like of float, shape (n,)
        Daily weights, kg.
    window_days : float
        Window length, days (> 0).
    max_loss_fraction : float
        Allowed loss over the window, in (0, 1); 0.05 is 5 %.
    min_days : int
        Fewest days with a weight a window must hold to be judged (>= 2).

    Returns
    -------
    list of Alert
        In time order.

    Raises
    ------
    ValueError
        On shape mismatch, days not increasing, or a setting out of range.

    """
    x = _day_numbers(days)
    y = np.asarray(kg, dtype=float)
    if y.shape != x.shape:
        raise ValueError(f"days and kg must have equal length, got {x.shape} and {y.shape}")
    if not window_days > 0:
        raise ValueError(f"window_days must be > 0, got {window_days!r}")
    if not 0.0 < max_loss_fraction < 1.0:
        raise ValueError(f"max_loss_fraction must be in (0, 1), got {max_loss_fraction!r}")
    if min_days < 2:
        raise ValueError(f"min_days must be >= 2, got {min_days!r}")
    if np.any(np.diff(x) <= 0):
        raise ValueError("days must be strictly increasing")
    days_list = list(days)
    alerts: list[Alert] = []
    run: Alert | None = None  # the worst window of the current episode
    run_end = -math.inf  # last day of the episode's latest alerting window
    for k in range(x.size):
        sel = (x >= x[k] - window_days) & (x <= x[k]) & np.isfinite(y)
        if np.count_nonzero(sel) < min_days:
            continue
        i0 = int(np.argmax(sel))
        # The line is judged between the first and last day it has data for, never extrapolated:
        # at the start of a history the window is not yet full and extrapolating its slope over
        # the whole window would turn noise into an alert.
        if x[k] - x[i0] < window_days / 2:
            continue
        slope, intercept = _theil_sen(x[sel], y[sel])
        start_kg = intercept + slope * x[i0]
        end_kg = intercept + slope * x[k]
        loss = (start_kg - end_kg) / start_kg
        if loss <= max_loss_fraction:
            continue
        alert = Alert(days_list[i0], days_list[k], float(start_kg), float(end_kg), float(loss))
        # Windows that overlap belong to one episode: one loss, one alert.
        if run is not None and x[i0] > run_end:
            alerts.append(run)
            run = None
        if run is None or alert.loss_fraction > run.loss_fraction:
            run = alert
        run_end = x[k]
    if run is not None:
        alerts.append(run)
    return alerts
