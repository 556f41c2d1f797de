"""Multi-layer perceptron body-weight recognition (thesis section 6.3, eqs. 68-79).

Inputs are the mean of the force maxima and the mean of the force minima in the chosen part of
the signal (section 6.3.2: peaks where the numerical derivative changes sign), optionally the
crossing time; one hidden layer of ``tanh`` neurons (5, the thesis's 1-5-1 structure) and a
linear output. Two batch training algorithms are implemented in numpy:

* ``"lm-br"``: Levenberg-Marquardt (eq. 73) with Bayesian regularisation (eqs. 74-79), the 5-step
  procedure of section 6.3.1, in the Gauss-Newton form of MacKay / Foresee and Hagan.
* ``"scg"``: Moller's scaled conjugate gradient, the 11 steps of section 6.3.1, on the mean
  square error.

Inputs and target are standardised with the training set's mean and standard deviation (stored
in the model) so the ``tanh`` units work in their useful range whatever the units.
Models are saved as versioned JSON (``MLPModel.to_json`` / ``from_json``); floats are written
with ``repr`` precision so a load reproduces the predictions bit for bit.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.estimate._base import (
    STATUS_OK,
    STATUS_OUT_OF_RANGE,
    WeightEstimate,
    effective_sample_count,
    prepare,
)

SCHEMA = "walkweigh.mlp_model"
SCHEMA_VERSION = 1
ALGORITHMS = ("lm-br", "scg")


@dataclass(frozen=True)
class MLPModel:
    """A trained 1-hidden-layer perceptron ``y = w2 . tanh(W1 x + b1) + b2`` (standardised).

    Attributes
    ----------
    w1 : numpy.ndarray, shape (h, d)
        Hidden weights.
    b1 : numpy.ndarray, shape (h,)
        Hidden biases.
    w2 : numpy.ndarray, shape (h,)
        Output weights.
    b2 : float
        Output bias.
    x_mean, x_std : numpy.ndarray, shape (d,)
        Input standardisation.
    y_mean, y_std : float
        Target standardisation.
    x_min, x_max : numpy.ndarray, shape (d,)
        Range of the training inputs (to flag extrapolation).
    features : tuple of str
        Names of the inputs, e.g. ``("mean_max_kg", "mean_min_kg")``.
    algorithm : str
        Training algorithm used.
    gamma : float
        Effective number of parameters (eq. 77) for ``"lm-br"``; NaN otherwise.
    residual_sd : float
        Standard deviation of the training residuals in target units.

    """

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: float
    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: float
    y_std: float
    x_min: np.ndarray
    x_max: np.ndarray
    features: tuple[str, ...]
    algorithm: str
    gamma: float
    residual_sd: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Evaluate the network.

        Parameters
        ----------
        x : numpy.ndarray, shape (n, d) or (d,)
            Inputs in the training units.

        Returns
        -------
        numpy.ndarray, shape (n,) (or a 0-d array for one input)
            Outputs in target units.

        """
        x = np.asarray(x, dtype=float)
        one = x.ndim == 1
        z = (np.atleast_2d(x) - self.x_mean) / self.x_std
        out = np.tanh(z @ self.w1.T + self.b1) @ self.w2 + self.b2
        y = out * self.y_std + self.y_mean
        return y[0] if one else y

    def to_json(self) -> str:
        """Serialise to versioned JSON (exact float round trip)."""
        doc = {
            "schema": SCHEMA,
            "version": SCHEMA_VERSION,
            "features": list(self.features),
            "algorithm": self.algorithm,
            "gamma": None if np.isnan(self.gamma) else self.gamma,
            "residual_sd": self.residual_sd,
            "w1": self.w1.tolist(),
            "b1": self.b1.tolist(),
            "w2": self.w2.tolist(),
            "b2": self.b2,
            "x_mean": self.x_mean.tolist(),
            "x_std": self.x_std.tolist(),
            "y_mean": self.y_mean,
            "y_std": self.y_std,
            "x_min": self.x_min.tolist(),
            "x_max": self.x_max.tolist(),
        }
        return json.dumps(doc, indent=1)

    @classmethod
    def from_json(cls, text: str) -> MLPModel:
        """Parse versioned JSON; raise ValueError on a wrong schema or version."""
        d = json.loads(text)
        if d.get("schema") != SCHEMA:
            raise ValueError(f"not an MLP model: schema {d.get('schema')!r} != {SCHEMA!r}")
        if d.get("version") != SCHEMA_VERSION:
            raise ValueError(f"unsupported MLP model version {d.get('version')!r}")

        def arr(k: str) -> np.ndarray:
            return np.asarray(d[k], dtype=float)

        return cls(
            arr("w1"),
            arr("b1"),
            arr("w2"),
            float(d["b2"]),
            arr("x_mean"),
            arr("x_std"),
            float(d["y_mean"]),
            float(d["y_std"]),
            arr("x_min"),
            arr("x_max"),
            tuple(d["features"]),
            str(d["algorithm"]),
            float("nan") if d["gamma"] is None else float(d["gamma"]),
            float(d["residual_sd"]),
        )

    def save(self, path: str | Path) -> None:
        """Write the model to a JSON file."""
        Path(path).write_text(self.to_json(), encoding="utf-8")


def load_mlp(path: str | Path) -> MLPModel:
    """Read a model written by ``MLPModel.save``."""
    return MLPModel.from_json(Path(path).read_text(encoding="utf-8"))


# --- network algebra on a flat parameter vector ------------------------------------------------


def _unpack(w: np.ndarray, d: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    i = 0
    w1 = w[i : i + h * d].reshape(h, d)
    i += h * d
    b1 = w[i : i + h]
    i += h
    w2 = w[i : i + h]
    i += h
    return w1, b1, w2, float(w[i])


def _forward(w: np.ndarray, z: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray]:
    w1, b1, w2, b2 = _unpack(w, z.shape[1], h)
    a = np.tanh(z @ w1.T + b1)
    return a @ w2 + b2, a


def _jacobian(w: np.ndarray, z: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Outputs and d(output)/d(w), eq. (68) on the residuals, shape (n, N)."""
    n, d = z.shape
    w1, b1, w2, b2 = _unpack(w, d, h)
    a = np.tanh(z @ w1.T + b1)
    out = a @ w2 + b2
    da = (1.0 - a**2) * w2  # d out / d (hidden pre-activation), (n, h)
    j_w1 = (da[:, :, None] * z[:, None, :]).reshape(n, h * d)
    j = np.hstack([j_w1, da, a, np.ones((n, 1))])
    return out, j


def _init(d: int, h: int, rng: np.random.Generator) -> np.ndarray:
    # Nguyen-Widrow-like scale: inputs are standardised, so unit-order weights spread the tanh
    # units over the data.
    n = h * d + 2 * h + 1
    return rng.normal(0.0, 1.0 / np.sqrt(d), n) * np.r_[np.ones(h * d + h), 0.5 * np.ones(h + 1)]


def _train_lm_br(
    z: np.ndarray, t: np.ndarray, h: int, rng: np.random.Generator, epochs: int
) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt with Bayesian regularisation: the 5 steps of section 6.3.1.

    Uses sum-of-squares forms ``E_D = sum e^2``, ``E_W = sum w^2`` (the thesis's eqs. 75-76 divide
    by N and n; the constants are absorbed into alpha and beta) and MacKay's updates
    ``gamma = N - 2 alpha tr(H^-1)``, ``alpha = gamma / (2 E_W)``, ``beta = (n - gamma) / (2 E_D)``
    with ``H = 2 beta J^T J + 2 alpha I`` (eqs. 77-79).
    """
    n = t.size
    w = _init(z.shape[1], h, rng)
    n_par = w.size
    alpha, beta = 0.0, 1.0  # step 1
    mu = 1e-3
    gamma = float(n_par)

    def perf(w_: np.ndarray) -> float:
        e_ = t - _forward(w_, z, h)[0]
        return beta * float(e_ @ e_) + alpha * float(w_ @ w_)

    for _ in range(epochs):
        out, j = _jacobian(w, z, h)
        e = t - out
        f0 = beta * float(e @ e) + alpha * float(w @ w)
        jtj = j.T @ j
        g = beta * (j.T @ e) - alpha * w  # -(1/2) gradient of F = beta E_D + alpha E_W
        # Step 2: one LM step on F (eq. 73 with the regularised Hessian); mu adapts.
        for _ in range(30):
            a = beta * jtj + (alpha + mu) * np.eye(n_par)
            step = np.linalg.solve(a, g)
            if perf(w + step) < f0:
                w = w + step
                mu = max(mu / 10.0, 1e-12)
                break
            mu *= 10.0
            if mu > 1e10:
                break
        else:
            pass
        # Steps 3-4: effective parameters and new alpha, beta.
        out, j = _jacobian(w, z, h)
        e = t - out
        e_d, e_w = float(e @ e), float(w @ w)
        hess = 2.0 * beta * (j.T @ j) + 2.0 * alpha * np.eye(n_par)
        if alpha > 0.0:
            gamma = float(n_par - 2.0 * alpha * np.trace(np.linalg.inv(hess)))
        else:
            gamma = float(n_par)
        gamma = float(np.clip(gamma, 1e-6, n_par))
        alpha = gamma / (2.0 * max(e_w, 1e-12))
        # gamma starts at every weight (alpha = 0): with no more crossings than weights,
        # n - gamma would take beta to ~0 and alpha would shrink the net to a constant
        # (gamma -> 0), a collapse seen on 17 crossings; so beta is never set below
        # 1 / (2 E_D), the noise the fit leaves (at convergence gamma < n and this is inert)
        beta = (n - min(gamma, n - 1.0)) / (2.0 * max(e_d, 1e-12))
        if mu > 1e10:  # step 5: converged (no further decrease possible)
            break
    return w, gamma


def _train_scg(
    z: np.ndarray, t: np.ndarray, h: int, rng: np.random.Generator, epochs: int
) -> np.ndarray:
    """Moller's scaled conjugate gradient on the mean square error: the 11 steps of 6.3.1."""
    n = t.size

    def err(w_: np.ndarray) -> float:
        e_ = t - _forward(w_, z, h)[0]
        return float(e_ @ e_) / n

    def grad(w_: np.ndarray) -> np.ndarray:
        out, j = _jacobian(w_, z, h)
        return -2.0 * (j.T @ (t - out)) / n

    w = _init(z.shape[1], h, rng)  # step 1
    n_par = w.size
    sigma, lam, lam_bar = 1e-4, 1e-6, 0.0
    r = -grad(w)
    p = r.copy()
    success = True
    delta = 0.0
    e_w = err(w)
    for k in range(1, epochs + 1):
        p2 = float(p @ p)
        if p2 == 0.0:
            break
        if success:  # step 2: second-order information along p
            sig_k = sigma / np.sqrt(p2)
            s = (grad(w + sig_k * p) - grad(w)) / sig_k
            delta = float(p @ s)
        delta = delta + (lam - lam_bar) * p2  # step 3: scale
        if delta <= 0.0:  # step 4: make the Hessian positive definite
            lam_bar = 2.0 * (lam - delta / p2)
            delta = -delta + lam * p2
            lam = lam_bar
        mu = float(p @ r)  # step 5: step size
        a_k = mu / delta
        e_new = err(w + a_k * p)
        cmp = 2.0 * delta * (e_w - e_new) / mu**2  # step 6: comparison parameter
        if cmp >= 0.0:  # step 7: successful reduction
            w = w + a_k * p
            e_w = e_new
            r_new = -grad(w)
            lam_bar = 0.0
            success = True
            if k % n_par == 0:  # step 8: restart
                p = r_new.copy()
            else:
                beta_k = (float(r_new @ r_new) - float(r_new @ r)) / mu
                p = r_new + beta_k * p
            r = r_new
            if cmp >= 0.75:  # step 9
                lam = 0.5 * lam
        else:
            lam_bar = lam
            success = False
        if cmp < 0.25:  # step 10
            lam = 4.0 * lam
        if float(r @ r) < 1e-20:  # step 11: terminate when the steepest descent vanishes
            break
    return w


def train_mlp(
    x: np.ndarray,
    y: np.ndarray,
    algorithm: str = "lm-br",
    hidden: int = 5,
    seed: int = 0,
    epochs: int | None = None,
    restarts: int = 3,
    features: tuple[str, ...] | None = None,
) -> MLPModel:
    """Train a 1-hidden-layer tanh perceptron with a linear output.

    Parameters
    ----------
    x : numpy.ndarray, shape (n, d)
        Training inputs (e.g. mean maxima and mean minima in kg).
    y : numpy.ndarray, shape (n,)
        Targets (static body weights in kg).
    algorithm : {"lm-br", "scg"}, optional
        Levenberg-Marquardt with Bayesian regularisation, or scaled conjugate gradient.
    hidden : int, optional
        Hidden neurons (5: the thesis's 1-5-1).
    seed : int, optional
        Seed of the weight initialisation.
    epochs : int or None, optional
        Iteration limit (default 300 for lm-br, 2000 for scg).
    restarts : int, optional
        Independent initialisations; the one with the lowest training error is kept.
    features : tuple of str or None, optional
        Input names stored in the model.

    Returns
    -------
    MLPModel
        The trained model.

    Raises
    ------
    ValueError
        On bad shapes, too few samples, non-finite data or an unknown algorithm.

    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or y.ndim != 1 or x.shape[0] != y.size:
        raise ValueError(f"need x of shape (n, d) and y of shape (n,), got {x.shape} and {y.shape}")
    if y.size < 3:
        raise ValueError(f"need at least 3 training samples, got {y.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("training data contain NaN or inf")
    if hidden < 1:
        raise ValueError(f"hidden must be >= 1, got {hidden}")
    d = x.shape[1]
    x_mean, x_std = x.mean(axis=0), x.std(axis=0)
    x_std = np.where(x_std > 0, x_std, 1.0)
    y_mean, y_std = float(y.mean()), float(y.std()) or 1.0
    z = (x - x_mean) / x_std
    t = (y - y_mean) / y_std
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(max(1, restarts)):
        if algorithm == "lm-br":
            w, gamma = _train_lm_br(z, t, hidden, rng, epochs or 300)
        else:
            w, gamma = _train_scg(z, t, hidden, rng, epochs or 2000), float("nan")
        e = t - _forward(w, z, hidden)[0]
        sse = float(e @ e)
        if best is None or sse < best[0]:
            best = (sse, w, gamma)
    sse, w, gamma = best
    w1, b1, w2, b2 = _unpack(w, d, hidden)
    dof = max(y.size - (gamma if np.isfinite(gamma) else w.size), 1.0)
    return MLPModel(
        w1.copy(),
        b1.copy(),
        w2.copy(),
        b2,
        x_mean,
        x_std,
        y_mean,
        y_std,
        x.min(axis=0),
        x.max(axis=0),
        features or tuple(f"x{i}" for i in range(d)),
        algorithm,
        gamma,
        float(np.sqrt(sse / dof) * y_std),
    )


# --- features and the estimator -----------------------------------------------------------------

FEATURES_2 = ("mean_max_kg", "mean_min_kg")
FEATURES_3 = ("mean_max_kg", "mean_min_kg", "crossing_time_s")


def peak_features(force_kg: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """Mean of the force maxima and mean of the minima (section 6.3.2).

    Peaks are where the numerical derivative changes sign. The raw signal also carries sensor
    noise and platform ringing, which would make every other sample a "peak"; as the thesis
    works on the filtered signal, a moving average over 1/8 s (about a quarter of the fastest
    step period) is applied first.

    Parameters
    ----------
    force_kg : numpy.ndarray, shape (n,)
        Force in kg.
    rate_hz : float
        Sample rate in Hz.

    Returns
    -------
    tuple of float
        ``(mean_max_kg, mean_min_kg)``; the maximum and minimum of the smoothed signal when it
        has no interior extremum of that kind.

    """
    n_win = int(max(1, round(rate_hz / 8.0)))
    if force_kg.size > n_win:
        k = np.ones(n_win) / n_win
        f = np.convolve(force_kg, k, mode="valid")
    else:
        f = force_kg
    d = np.diff(f)
    s = np.sign(d)
    maxima = np.flatnonzero((s[:-1] > 0) & (s[1:] <= 0)) + 1
    minima = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0)) + 1
    mx = float(np.mean(f[maxima])) if maxima.size else float(np.max(f))
    mn = float(np.mean(f[minima])) if minima.size else float(np.min(f))
    return mx, mn


def features_of(force_kg: np.ndarray, rate_hz: float, names: tuple[str, ...]) -> np.ndarray:
    """Feature vector of one interval in the order of ``names``, shape (d,)."""
    mx, mn = peak_features(force_kg, rate_hz)
    table = {"mean_max_kg": mx, "mean_min_kg": mn, "crossing_time_s": force_kg.size / rate_hz}
    return np.array([table[n] for n in names])


def estimate_mlp(samples_kg: np.ndarray, rate_hz: float, model: MLPModel) -> WeightEstimate:
    """Weigh one interval with a trained perceptron (section 6.3.2).

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.
    model : MLPModel
        Trained network whose ``features`` say which inputs to compute.

    Returns
    -------
    WeightEstimate
        ``"out_of_training_range"`` when an input lies outside the training range (the thesis
        notes the network cannot answer untrained situations); the uncertainty is the training
        residual SD combined with the interval's own standard error.

    """
    p = prepare(samples_kg, rate_hz, "mlp")
    if isinstance(p, WeightEstimate):
        return p
    f = features_of(p.force_kg, p.rate_hz, model.features)
    w = float(model.predict(f))
    sem = float(np.std(p.force_kg, ddof=1) / np.sqrt(effective_sample_count(p.force_kg)))
    sigma = float(np.hypot(model.residual_sd, sem))
    span = model.x_max - model.x_min
    outside = (f < model.x_min - 0.05 * span) | (f > model.x_max + 0.05 * span)
    if np.any(outside):
        names = ", ".join(n for n, o in zip(model.features, outside, strict=True) if o)
        return WeightEstimate(w, sigma, STATUS_OUT_OF_RANGE, "mlp", f"outside training: {names}")
    return WeightEstimate(w, sigma, STATUS_OK, "mlp")


#: Model used by ``ESTIMATORS["mlp"]``; written by ``services.estimate.training.train_models``.
DEFAULT_MODEL_PATH = Path(__file__).with_name("models") / "mlp_default.json"


@functools.cache
def _default_model() -> MLPModel | None:
    # Read once on first use; None when no model has been trained and shipped yet.
    if not DEFAULT_MODEL_PATH.exists():
        return None
    return load_mlp(DEFAULT_MODEL_PATH)


def estimate_mlp_default(samples_kg: np.ndarray, rate_hz: float) -> WeightEstimate:
    """Weigh one interval with the shipped model ``models/mlp_default.json``.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.

    Returns
    -------
    WeightEstimate
        As ``estimate_mlp``; unweighable (reason says so) when no model file is shipped.

    """
    model = _default_model()
    if model is None:
        return WeightEstimate(None, None, "unweighable", "mlp", f"no model at {DEFAULT_MODEL_PATH}")
    return estimate_mlp(samples_kg, rate_hz, model)
