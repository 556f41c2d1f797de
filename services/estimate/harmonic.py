"""Gait-harmonic estimator: a mean plus the harmonics of the stride, fitted by least squares.

Beyond the thesis. While a cow walks, the vertical force oscillates about her weight with the
periodic gait (thesis section 6.1: the force of the pendulum model repeats every step, at twice the
leg swing frequency). Over whole strides the oscillation averages out; over a fraction of a stride
a plain mean is biased by the part of a cycle it happens to cover. So the force is modelled as

    f(t) = W + sum_{k=1..K} (a_k cos(2 pi k f_b t) + b_k sin(2 pi k f_b t)) + noise,

with an unknown base frequency ``f_b`` (the leg-swing frequency; its second harmonic is the step
frequency the thesis describes), and ``W`` is the weight. For each trial ``f_b`` the model is linear
in ``(W, a, b)``; it is solved as a Bayesian linear regression with a flat prior on ``W`` and a
zero-mean Gaussian prior on the harmonic amplitudes (scale ``amplitude_prior`` times the mean
force). The prior is what keeps the estimator graceful when the interval covers less than a cycle:
then the data cannot separate a slow oscillation from the mean, and the estimate shrinks towards
the plain mean instead of exploding. The evidence (which penalises the extra freedom of low base
frequencies) is computed on a frequency grid; ``W`` is averaged over the grid weighted by it
(Bayesian model averaging), and the most probable grid frequency gives the harmonic amplitudes.
All grid frequencies are solved in one batch, each by one
eigendecomposition of its normal matrix, which makes the noise-variance fixed point closed-form
(see ``_solve``).

The uncertainty is the posterior standard deviation of ``W`` with the noise variance estimated from
the residuals, inflated by ``sqrt(n / n_eff)`` of the residuals so unmodelled, correlated residuals
(irregular steps) are not mistaken for independent noise. The method needs no training and no
sample-rate-specific constant: frequencies are in Hz and the prior is relative to the load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.estimate._base import (
    STATUS_LOW_CONFIDENCE,
    STATUS_OK,
    WeightEstimate,
    effective_sample_count,
    prepare,
)


@dataclass(frozen=True)
class HarmonicParams:
    """Settings of the gait-harmonic estimator.

    Attributes
    ----------
    f_min_hz, f_max_hz : float
        Search range of the base frequency in Hz, ``0 < f_min_hz < f_max_hz``. The dominant
        force oscillation is the step (twice the leg swing, thesis Fig. 6.9), about 1-3 Hz for a
        walking cow; the range is kept wide on purpose. A lower bound far below one cycle per
        interval lets slow terms trade off with the mean, which is what made 0.3 Hz worse in
        the synthetic comparison.
    n_harmonics : int
        Harmonics of the base frequency in the model, >= 1.
    amplitude_prior : float
        Prior standard deviation of each harmonic coefficient as a fraction of the mean force, > 0.
    grid_oversampling : float
        Frequency-grid points per ``1 / Tc`` resolution step, >= 1.
    min_cycles : float
        Fewer cycles of the dominant component than this in the interval gives
        ``"low_confidence"``, > 0.
    max_relative_uncertainty : float
        An uncertainty above this fraction of the weight gives ``"low_confidence"``, > 0.
    max_relative_residual : float
        A residual RMS above this fraction of the weight gives ``"low_confidence"``, > 0.

    """

    f_min_hz: float = 0.8
    f_max_hz: float = 4.0
    n_harmonics: int = 2
    amplitude_prior: float = 0.05
    grid_oversampling: float = 4.0
    min_cycles: float = 1.0
    max_relative_uncertainty: float = 0.01
    max_relative_residual: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 < self.f_min_hz < self.f_max_hz:
            raise ValueError(
                f"need 0 < f_min_hz < f_max_hz, got {self.f_min_hz} and {self.f_max_hz}"
            )
        if self.n_harmonics < 1:
            raise ValueError(f"n_harmonics must be >= 1, got {self.n_harmonics}")
        if self.amplitude_prior <= 0.0:
            raise ValueError(f"amplitude_prior must be > 0, got {self.amplitude_prior}")
        if self.grid_oversampling < 1.0:
            raise ValueError(f"grid_oversampling must be >= 1, got {self.grid_oversampling}")
        for name in ("min_cycles", "max_relative_uncertainty", "max_relative_residual"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class HarmonicFit:
    """The fitted gait model of one interval.

    Attributes
    ----------
    weight_kg : float
        Posterior mean of the constant term ``W`` in kg, averaged over the frequency posterior.
    sigma_weight_kg : float
        Its posterior standard deviation in kg (before the residual-correlation inflation),
        including the spread between frequencies.
    base_hz : float
        Most probable base frequency in Hz.
    amplitudes_kg : numpy.ndarray, shape (K,)
        Amplitude ``sqrt(a_k**2 + b_k**2)`` of each harmonic in kg at the most probable frequency.
    residual_rms_kg : float
        RMS of the residuals in kg.
    n_eff : float
        Effective number of independent residuals.
    log_evidence : float
        Log marginal likelihood at ``base_hz`` (up to a constant).

    """

    weight_kg: float
    sigma_weight_kg: float
    base_hz: float
    amplitudes_kg: np.ndarray
    residual_rms_kg: float
    n_eff: float
    log_evidence: float


#: Largest number of design-matrix elements (grid points x samples x parameters) built at once; the
#: frequency grid is solved in chunks of at most this size, so memory stays bounded (~8 MB) for long
#: intervals while short ones are solved in one batch.
_BATCH_ELEMENTS = 1_000_000


def _design(t: np.ndarray, f0_hz: float, df_hz: float, g: int, k: int) -> np.ndarray:
    """Design matrices ``[1, cos(h w t), sin(h w t)]_{h=1..k}`` at ``f = f0_hz + i df_hz``, ``i < g``.

    Shape (g, n, 2k+1). The phasors ``exp(2 pi i f t)`` of the uniform grid are products of a
    phasor at every ``b``-th grid frequency and one of the ``b`` offsets ``j df_hz`` (``b ~ sqrt(g)``),
    and the harmonics are its powers: ~2 sqrt(g) instead of 2 k g sines and cosines per sample,
    each entry within a few units in the last place of the directly evaluated one.
    """
    b = max(1, int(np.ceil(np.sqrt(g))))
    anchors = np.exp(2j * np.pi * (f0_hz + df_hz * np.arange(0, g, b))[:, None] * t)
    offsets = np.exp(2j * np.pi * (df_hz * np.arange(b))[:, None] * t)
    z = (anchors[:, None, :] * offsets[None, :, :]).reshape(-1, t.size)[:g]
    phi = np.empty((g, t.size, 2 * k + 1))
    phi[:, :, 0] = 1.0
    zh = z
    for h in range(1, k + 1):
        if h > 1:
            zh = zh * z
        phi[:, :, 2 * h - 1] = zh.real
        phi[:, :, 2 * h] = zh.imag
    return phi


def _solve(
    t: np.ndarray, y: np.ndarray, f0_hz: float, df_hz: float, g: int, k: int, prior_sd: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Solve the Bayesian linear model at the ``g`` frequencies ``f0_hz + i df_hz`` at once.

    At each frequency the posterior precision is ``A = Phi'Phi / s2 + diag(prior)`` with the noise
    variance ``s2`` found by a fixed point. The harmonics share one prior precision ``d`` and the
    constant has ``d0``, so ``A = (Phi'Phi + s2 d I) / s2 + (d0 - d) e0 e0'``: one eigendecomposition
    ``Phi'Phi = Q diag(lam) Q'`` per frequency gives ``(Phi'Phi + s2 d I)^-1`` for every ``s2`` in
    closed form, and the rank-one term follows by Sherman-Morrison (inverse) and the matrix
    determinant lemma (evidence). All frequencies are vectors of one batch; no solve per step.

    Returns
    -------
    log_ev : numpy.ndarray, shape (G,)
        Log evidence at each frequency (up to a constant).
    m : numpy.ndarray, shape (G, p)
        Posterior mean of ``(W, a_1, b_1, ...)``.
    var_w : numpy.ndarray, shape (G,)
        Posterior variance of ``W``.
    rss : numpy.ndarray, shape (G,)
        Residual sum of squares.

    """
    phi = _design(t, f0_hz, df_hz, g, k)
    n, p = phi.shape[1:]
    # The constant gets a vague prior (1e3 x the harmonics') so it is effectively free.
    d = 1.0 / prior_sd**2
    d0 = 1.0 / (1e3 * prior_sd) ** 2
    c = d0 - d
    prior_prec = np.full(p, d)
    prior_prec[0] = d0
    phi_t = phi.transpose(0, 2, 1)
    lam, q = np.linalg.eigh(phi_t @ phi)  # (G, p), (G, p, p): Phi'Phi = q diag(lam) q'
    lam = np.maximum(lam, 0.0)  # a Gram matrix is positive semi-definite
    u = np.einsum("gij,gi->gj", q, phi_t @ y)  # q' Phi'y
    q0 = q[:, 0, :]  # q' e0
    q_sq = q**2

    def posterior(sigma2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Posterior mean, diag(A^-1), 1 + c e0'B^-1 e0 (B = A without the rank-one term), rss."""
        w = 1.0 / (lam + (sigma2 * d)[:, None])  # B^-1 = s2 q diag(w) q'
        zu, zq = w * u, w * q0
        b00 = sigma2 * np.sum(q0 * zq, axis=1)  # e0'B^-1 e0
        den = 1.0 + c * b00
        beta = c * sigma2 * np.sum(q0 * zu, axis=1) / den
        m = np.einsum("gij,gj->gi", q, zu - beta[:, None] * zq)
        b_e0 = sigma2[:, None] * np.einsum("gij,gj->gi", q, zq)  # B^-1 e0
        diag = sigma2[:, None] * np.einsum("gij,gj->gi", q_sq, w) - c * b_e0**2 / den[:, None]
        r = y - np.einsum("gnp,gp->gn", phi, m)
        return m, diag, den, np.einsum("gn,gn->g", r, r)

    # Noise variance by fixed-point on the residuals (two passes are enough for the evidence).
    sigma2 = np.full(g, max(float(np.var(y)) * 0.1, 1e-12))
    for _ in range(3):
        m, diag, den, rss = posterior(sigma2)
        gamma = p - diag @ prior_prec
        sigma2 = np.maximum(rss / np.maximum(n - gamma, 1.0), 1e-12)
    m, diag, den, rss = posterior(sigma2)
    # log det A = sum log(lam / s2 + d) + log(1 + c e0'B^-1 e0)
    log_det = np.sum(np.log(lam / sigma2[:, None] + d), axis=1) + np.log(den)
    log_ev = (
        -0.5 * rss / sigma2
        - 0.5 * (m**2 @ prior_prec)
        - 0.5 * log_det
        + 0.5 * float(np.sum(np.log(prior_prec)))
        - 0.5 * n * np.log(sigma2)
    )
    return log_ev, m, diag[:, 0], rss


def fit_harmonics(
    t_s: np.ndarray, force_kg: np.ndarray, params: HarmonicParams = HarmonicParams()
) -> HarmonicFit:
    """Fit mean plus gait harmonics to one interval.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Sample times in s (need not be uniform: NaN samples may have been dropped).
    force_kg : numpy.ndarray, shape (n,)
        Force in kg, finite.
    params : HarmonicParams, optional
        Estimator settings.

    Returns
    -------
    HarmonicFit
        The best model over the frequency search.

    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(force_kg, dtype=float)
    n = y.size
    k = params.n_harmonics
    # Keep the linear system determined: at least ~3 samples per free parameter.
    k = int(max(1, min(k, (n // 3 - 1) // 2)))
    t0 = t - 0.5 * (t[0] + t[-1])  # centring decorrelates the constant from odd terms
    scale = float(np.mean(y))
    prior_sd = params.amplitude_prior * abs(scale)
    span = max(float(t[-1] - t[0]), 1e-6)
    # Grid resolution 1/(oversampling * K * span): a base-frequency error below it moves the phase
    # of the highest harmonic over the interval by less than 2 pi / oversampling, so no evidence
    # peak falls between grid points (no finer search follows: the average over the grid needs none).
    df = 1.0 / (params.grid_oversampling * k * span)
    grid = np.arange(params.f_min_hz, params.f_max_hz + 0.5 * df, df)
    chunk = max(1, _BATCH_ELEMENTS // (n * (2 * k + 1)))
    parts = [_solve(t0, y, params.f_min_hz + j * df, df, min(chunk, grid.size - j), k, prior_sd)
             for j in range(0, grid.size, chunk)]
    ev, ms, v_f, rsss = (np.concatenate(c) for c in zip(*parts, strict=True))
    i = int(np.argmax(ev))
    # Average over the frequency posterior instead of trusting its peak: with only a cycle or two
    # in the interval several frequencies explain the data about equally well, and their spread
    # of W is the honest uncertainty (Bayesian model averaging over the grid).
    post = np.exp(ev - ev[i])
    post /= post.sum()
    w_f = np.ascontiguousarray(ms[:, 0])
    w_bma = float(post @ w_f)
    var_bma = float(post @ (v_f + (w_f - w_bma) ** 2))
    best_f = float(grid[i])
    m, rss = ms[i], float(rsss[i])
    resid = y - _design(t0, best_f, df, 1, k)[0] @ m
    amps = np.hypot(m[1::2], m[2::2])
    return HarmonicFit(
        weight_kg=w_bma,
        sigma_weight_kg=float(np.sqrt(var_bma)),
        base_hz=best_f,
        amplitudes_kg=amps,
        residual_rms_kg=float(np.sqrt(rss / n)),
        n_eff=effective_sample_count(resid),
        log_evidence=float(ev[i]),
    )


def estimate_harmonic(
    samples_kg: np.ndarray, rate_hz: float, params: HarmonicParams = HarmonicParams()
) -> WeightEstimate:
    """Estimate the weight as the constant term of a mean-plus-gait-harmonics fit.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg; a few NaNs are ignored.
    rate_hz : float
        Sample rate in Hz (any: 50-200 Hz and beyond).
    params : HarmonicParams, optional
        Estimator settings.

    Returns
    -------
    WeightEstimate
        The inverse-variance combination of the harmonic fit and the plain mean (see comments).
        ``"low_confidence"`` when the interval holds fewer than ``min_cycles`` cycles of the
        dominant harmonic, or the uncertainty or residuals are large relative to the weight.

    """
    p = prepare(samples_kg, rate_hz, "harmonic")
    if isinstance(p, WeightEstimate):
        return p
    fit = fit_harmonics(p.t_s, p.force_kg, params)
    inflation = np.sqrt(p.force_kg.size / fit.n_eff)
    # The plain mean is a competing estimate whose error, for the fitted oscillation, is the
    # window average of each harmonic: amplitude * sinc(k f_b Tc), of random phase (RMS 1/sqrt 2).
    # When the interval holds less than a cycle the harmonic fit is ill-determined and this
    # error is smaller, so the two are combined by inverse variance.
    k = np.arange(1, fit.amplitudes_kg.size + 1)
    var_mean = float(
        np.sum((fit.amplitudes_kg * np.sinc(k * fit.base_hz * p.duration_s)) ** 2) / 2.0
        + fit.residual_rms_kg**2 / fit.n_eff
    )
    var_fit = fit.sigma_weight_kg**2
    mean_kg = float(np.mean(p.force_kg))
    if var_mean <= 0.0:
        w, var = mean_kg, 0.0
    else:
        gain = var_mean / (var_mean + var_fit)
        w = float(gain * fit.weight_kg + (1.0 - gain) * mean_kg)
        var = var_fit * var_mean / (var_fit + var_mean)
    sigma = float(np.sqrt(var) * inflation)
    reasons = []
    if fit.amplitudes_kg.size:
        dom = int(np.argmax(fit.amplitudes_kg)) + 1
        cycles = p.duration_s * dom * fit.base_hz
        # Only a visible oscillation (above noise) makes the cycle count matter.
        if fit.amplitudes_kg[dom - 1] > 2.0 * fit.residual_rms_kg and cycles < params.min_cycles:
            reasons.append(f"{cycles:.2f} gait cycles < {params.min_cycles}")
    if sigma > params.max_relative_uncertainty * abs(w):
        reasons.append(f"uncertainty {sigma:.1f} kg > {params.max_relative_uncertainty:.1%}")
    if fit.residual_rms_kg > params.max_relative_residual * abs(w):
        reasons.append(f"residual RMS {fit.residual_rms_kg:.1f} kg")
    status = STATUS_LOW_CONFIDENCE if reasons else STATUS_OK
    return WeightEstimate(w, sigma, status, "harmonic", "; ".join(reasons))
