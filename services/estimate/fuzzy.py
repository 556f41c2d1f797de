"""Takagi-Sugeno fuzzy body-weight recognition (thesis section 6.2, eqs. 45-67).

A crossing's force is approximated by a single-input Takagi-Sugeno model with two Gaussian
membership functions (eqs. 54-60) whose centres and widths follow the crossing time ``Tc``
(section 6.2.1): ``c1 = 0``, ``c2 = Tc``, ``a1 = a2 = 0.6 Tc``. Only the consequents
``P = (p1, r1, p2, r2)`` are fitted, by the recursive least squares of eqs. (65)-(67) with
``S = 10 I``. A database holds such models for crossings of known static weight (Table 6.1 is the
shipped default). A new crossing is weighed by the surface comparison of section 6.2.2: the
database model with the nearest crossing time is shifted up or down until the signed area between
its curve and the new curve vanishes, and that shift is added to the database weight. Beyond 5 s
the cow is practically standing and the force is simply averaged (section 7.5).

The input ``x`` is in samples, as in the thesis (Table 6.1 was fitted on 100 Hz sample indices).
To make models independent of the sample rate, ``x`` is always the time in units of
``1 / x_rate_hz`` (100 Hz for Table 6.1), whatever rate the crossing was recorded at.

The surface comparison is done over the normalised position ``u = x / Tc`` in [0, 1] of both
curves ("if centred and adjusted to the same number on the horizontal axis they would create a
close match", section 6.2.1); the offset minimising the total signed area is then exactly the
difference of the two curves' means.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.estimate._base import (
    STATUS_LOW_CONFIDENCE,
    STATUS_OK,
    STATUS_OUT_OF_RANGE,
    WeightEstimate,
    effective_sample_count,
    prepare,
)

SCHEMA = "walkweigh.fuzzy_database"
SCHEMA_VERSION = 1
DEFAULT_DATABASE_PATH = Path(__file__).with_name("models") / "fuzzy_table61.json"
#: Section 7.5: crossings longer than this are averaged, the cow being practically stationary.
AVERAGE_BEYOND_S = 5.0
#: Section 6.2.1: "one fuzzy model could not represent stride differing more than 0.1 seconds".
MATCH_TOLERANCE_S = 0.1
#: Eq. (67): initial RLS covariance S = 10 I.
S_INIT = 10.0


@dataclass(frozen=True)
class FuzzyModel:
    """A 2-MF Takagi-Sugeno model of one crossing (one column of Table 6.1).

    Attributes
    ----------
    crossing_time_s : float
        Crossing time ``Tc`` in s the model was fitted for, > 0.
    weight_kg : float
        Static body weight in kg of the cow of that crossing (None-free; 0 for a curve only).
    p1, r1, p2, r2 : float
        Consequent parameters of eqs. (57)-(58); ``p`` in kg per x unit, ``r`` in kg.

    """

    crossing_time_s: float
    weight_kg: float
    p1: float
    r1: float
    p2: float
    r2: float

    def __post_init__(self) -> None:
        if not self.crossing_time_s > 0.0:
            raise ValueError(f"crossing_time_s must be > 0, got {self.crossing_time_s}")

    @property
    def params(self) -> np.ndarray:
        """Consequents as the vector ``P = (p1, r1, p2, r2)`` of eq. (64), shape (4,)."""
        return np.array([self.p1, self.r1, self.p2, self.r2])


def regressors(x: np.ndarray, tc_x: float, width_factor: float = 0.6) -> np.ndarray:
    """Regressor matrix of eq. (63) for every input value.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,)
        Input (time in x units, i.e. samples at the model's x rate).
    tc_x : float
        Crossing time in x units: the centre ``c2`` of the second membership function.
    width_factor : float, optional
        Width ``a1 = a2 = width_factor * tc_x`` of both Gaussians (0.6 in the thesis).

    Returns
    -------
    numpy.ndarray, shape (n, 4)
        Rows ``(w1 x, w1, w2 x, w2)`` with the normalised firing strengths of eqs. (55)-(60).

    """
    a = width_factor * tc_x
    w1 = np.exp(-((x / a) ** 2))  # eq. (59), c1 = 0
    w2 = np.exp(-(((x - tc_x) / a) ** 2))  # eq. (60), c2 = Tc
    s = w1 + w2
    n1, n2 = w1 / s, w2 / s  # eqs. (55)-(56)
    return np.column_stack([n1 * x, n1, n2 * x, n2])


def evaluate(
    model: FuzzyModel, x: np.ndarray, x_rate_hz: float = 100.0, width_factor: float = 0.6
) -> np.ndarray:
    """Output of a fuzzy model, eq. (61).

    Parameters
    ----------
    model : FuzzyModel
        The model.
    x : numpy.ndarray, shape (n,)
        Input in x units.
    x_rate_hz : float, optional
        Rate defining the x unit, Hz.
    width_factor : float, optional
        Membership width factor.

    Returns
    -------
    numpy.ndarray, shape (n,)
        Force in kg.

    """
    return regressors(x, model.crossing_time_s * x_rate_hz, width_factor) @ model.params


def fit_rls(x: np.ndarray, y: np.ndarray, tc_x: float, width_factor: float = 0.6) -> np.ndarray:
    """Fit the consequents by recursive least squares, eqs. (65)-(67).

    Parameters
    ----------
    x : numpy.ndarray, shape (n,)
        Input in x units.
    y : numpy.ndarray, shape (n,)
        Force in kg.
    tc_x : float
        Crossing time in x units.
    width_factor : float, optional
        Membership width factor.

    Returns
    -------
    numpy.ndarray, shape (4,)
        ``P = (p1, r1, p2, r2)`` after one pass over the samples from ``P = 0``, ``S = 10 I``.

    """
    xs = regressors(x, tc_x, width_factor)
    p = np.zeros(4)
    s = S_INIT * np.eye(4)
    for xk, yk in zip(xs, y, strict=True):
        sx = s @ xk
        s = s - np.outer(sx, sx) / (1.0 + xk @ sx)  # eq. (66)
        p = p + s @ xk * (yk - xk @ p)  # eq. (65), with the updated S (standard RLS gain)
    return p


@dataclass(frozen=True)
class FuzzyDatabase:
    """A database of fuzzy models (Table 6.1 style), chosen from by crossing time.

    Attributes
    ----------
    models : tuple of FuzzyModel
        At least one model.
    x_rate_hz : float
        Rate in Hz that defines the x unit of the models' ``p`` parameters.
    width_factor : float
        Membership width factor (0.6 in the thesis).
    source : str
        Free-text provenance.

    """

    models: tuple[FuzzyModel, ...]
    x_rate_hz: float = 100.0
    width_factor: float = 0.6
    source: str = ""
    _times: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.models:
            raise ValueError("a fuzzy database needs at least one model")
        if not self.x_rate_hz > 0.0:
            raise ValueError(f"x_rate_hz must be > 0, got {self.x_rate_hz}")
        if not self.width_factor > 0.0:
            raise ValueError(f"width_factor must be > 0, got {self.width_factor}")
        object.__setattr__(
            self, "_times", np.array([m.crossing_time_s for m in self.models], dtype=float)
        )

    def nearest(self, crossing_time_s: float, k: int = 1) -> list[FuzzyModel]:
        """Return the ``k`` models with the nearest crossing times (thesis: ``k = 1``)."""
        order = np.argsort(np.abs(self._times - crossing_time_s), kind="stable")
        return [self.models[i] for i in order[: max(1, k)]]

    @property
    def time_range_s(self) -> tuple[float, float]:
        """Smallest and largest crossing time in the database, s."""
        return float(self._times.min()), float(self._times.max())

    def to_json(self) -> str:
        """Serialise to the versioned JSON format of ``models/fuzzy_table61.json``."""
        doc = {
            "schema": SCHEMA,
            "version": SCHEMA_VERSION,
            "source": self.source,
            "x_rate_hz": self.x_rate_hz,
            "width_factor": self.width_factor,
            "models": [
                {
                    "crossing_time_s": m.crossing_time_s,
                    "weight_kg": m.weight_kg,
                    "p1": m.p1,
                    "r1": m.r1,
                    "p2": m.p2,
                    "r2": m.r2,
                }
                for m in self.models
            ],
        }
        return json.dumps(doc, indent=1)

    @classmethod
    def from_json(cls, text: str) -> FuzzyDatabase:
        """Parse the versioned JSON format; raise ValueError on a wrong schema or version."""
        doc = json.loads(text)
        if doc.get("schema") != SCHEMA:
            raise ValueError(f"not a fuzzy database: schema {doc.get('schema')!r} != {SCHEMA!r}")
        if doc.get("version") != SCHEMA_VERSION:
            raise ValueError(f"unsupported fuzzy database version {doc.get('version')!r}")
        models = tuple(
            FuzzyModel(
                float(m["crossing_time_s"]),
                float(m["weight_kg"]),
                float(m["p1"]),
                float(m["r1"]),
                float(m["p2"]),
                float(m["r2"]),
            )
            for m in doc["models"]
        )
        return cls(
            models,
            float(doc.get("x_rate_hz", 100.0)),
            float(doc.get("width_factor", 0.6)),
            str(doc.get("source", "")),
        )


def load_fuzzy_database(path: str | Path | None = None) -> FuzzyDatabase:
    """Load a fuzzy database file (default: the shipped Table 6.1).

    Parameters
    ----------
    path : str or pathlib.Path or None, optional
        JSON file; None for ``models/fuzzy_table61.json``.

    Returns
    -------
    FuzzyDatabase
        The parsed database.

    """
    p = DEFAULT_DATABASE_PATH if path is None else Path(path)
    return FuzzyDatabase.from_json(p.read_text(encoding="utf-8"))


@functools.cache
def _default_db() -> FuzzyDatabase:
    # The shipped file is read once, on first use, and never changes at run time.
    return load_fuzzy_database()


@dataclass(frozen=True)
class SurfaceMatch:
    """Result of the surface comparison of section 6.2.2.

    Attributes
    ----------
    model : FuzzyModel
        The database model chosen by crossing time.
    offset_kg : float
        Shift of the database curve that zeroes the signed area between the curves, kg.
    weight_kg : float
        ``model.weight_kg + offset_kg``.

    """

    model: FuzzyModel
    offset_kg: float
    weight_kg: float


def surface_match(
    new_params: np.ndarray, crossing_time_s: float, db: FuzzyDatabase, k_nearest: int = 1
) -> SurfaceMatch:
    """Match a new crossing's fuzzy curve against the database (section 6.2.2).

    Parameters
    ----------
    new_params : numpy.ndarray, shape (4,)
        Consequents ``P`` of the new crossing's model (fitted with the same x unit as ``db``).
    crossing_time_s : float
        Crossing time of the new crossing in s.
    db : FuzzyDatabase
        Database of models.
    k_nearest : int, optional
        Average the results of this many nearest models (1 = the thesis's rule).

    Returns
    -------
    SurfaceMatch
        Offset and weight; with ``k_nearest > 1`` the first model and mean offset/weight.

    """
    u = np.linspace(0.0, 1.0, 201)
    new = FuzzyModel(crossing_time_s, 0.0, *map(float, new_params))
    y_new = evaluate(new, u * crossing_time_s * db.x_rate_hz, db.x_rate_hz, db.width_factor)
    chosen = db.nearest(crossing_time_s, k_nearest)
    offsets, weights = [], []
    for m in chosen:
        y_db = evaluate(m, u * m.crossing_time_s * db.x_rate_hz, db.x_rate_hz, db.width_factor)
        # The total signed area between y_new and y_db + d is zero exactly at d = mean difference
        # (trapezoidal integration over the common normalised axis).
        d = float(np.trapezoid(y_new - y_db, u))
        offsets.append(d)
        weights.append(m.weight_kg + d)
    return SurfaceMatch(chosen[0], float(np.mean(offsets)), float(np.mean(weights)))


def estimate_fuzzy(
    samples_kg: np.ndarray,
    rate_hz: float,
    db: FuzzyDatabase | None = None,
    k_nearest: int = 1,
    name: str = "fuzzy",
) -> WeightEstimate:
    """Weigh one interval with the fuzzy database method (section 6.2.2).

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.
    db : FuzzyDatabase or None, optional
        Model database; None for the shipped Table 6.1.
    k_nearest : int, optional
        Number of nearest database models averaged (1 = thesis).
    name : str, optional
        Method name reported in the estimate.

    Returns
    -------
    WeightEstimate
        ``"out_of_training_range"`` when no database model lies within 0.1 s of the crossing
        time (and it is under 5 s); beyond 5 s the plain mean, status ``"ok"``.

    """
    p = prepare(samples_kg, rate_hz, name)
    if isinstance(p, WeightEstimate):
        return p
    db = _default_db() if db is None else db
    tc = p.duration_s
    n_eff = effective_sample_count(p.force_kg)
    if tc > AVERAGE_BEYOND_S:
        sem = float(np.std(p.force_kg, ddof=1) / np.sqrt(n_eff))
        return WeightEstimate(float(np.mean(p.force_kg)), sem, STATUS_OK, name)
    x = p.t_s * db.x_rate_hz
    tc_x = tc * db.x_rate_hz
    params = fit_rls(x, p.force_kg, tc_x, db.width_factor)
    match = surface_match(params, tc, db, k_nearest)
    resid = p.force_kg - regressors(x, tc_x, db.width_factor) @ params
    sem = float(np.std(resid, ddof=1) / np.sqrt(effective_sample_count(resid)))
    gap = abs(match.model.crossing_time_s - tc)
    if gap > MATCH_TOLERANCE_S:
        status, reason = STATUS_OUT_OF_RANGE, (
            f"nearest database crossing time {match.model.crossing_time_s:.2f} s is "
            f"{gap:.2f} s from {tc:.2f} s"
        )
    elif tc < 0.5:
        status, reason = STATUS_LOW_CONFIDENCE, f"interval {tc:.2f} s < 0.5 s"
    else:
        status, reason = STATUS_OK, ""
    return WeightEstimate(match.weight_kg, sem, status, name, reason)


def build_fuzzy_database(
    crossings: Sequence[tuple[np.ndarray, float]],
    weights: Sequence[float],
    x_rate_hz: float = 100.0,
    width_factor: float = 0.6,
    source: str = "built from crossings with known static weights",
) -> FuzzyDatabase:
    """Build a database of fuzzy models from crossings of known static weight (section 6.2.1).

    Parameters
    ----------
    crossings : sequence of (numpy.ndarray, float)
        Each crossing's alone-full force samples in kg, shape (n,), and its sample rate in Hz.
    weights : sequence of float
        Static body weight of each crossing's cow in kg; same length as ``crossings``.
    x_rate_hz : float, optional
        Rate defining the x unit of the stored models (100 Hz, as Table 6.1).
    width_factor : float, optional
        Membership width factor.
    source : str, optional
        Provenance text stored in the file.

    Returns
    -------
    FuzzyDatabase
        One model per usable crossing, sorted by crossing time.

    Raises
    ------
    ValueError
        If the lengths differ or no crossing is usable.

    """
    if len(crossings) != len(weights):
        raise ValueError(f"{len(crossings)} crossings but {len(weights)} weights")
    models = []
    for (samples, rate), w in zip(crossings, weights, strict=True):
        p = prepare(samples, rate, "fuzzy")
        if isinstance(p, WeightEstimate) or p.duration_s > AVERAGE_BEYOND_S:
            continue
        tc_x = p.duration_s * x_rate_hz
        params = fit_rls(p.t_s * x_rate_hz, p.force_kg, tc_x, width_factor)
        models.append(FuzzyModel(p.duration_s, float(w), *map(float, params)))
    if not models:
        raise ValueError("no usable crossing (all empty, unweighable or longer than 5 s)")
    models.sort(key=lambda m: m.crossing_time_s)
    return FuzzyDatabase(tuple(models), x_rate_hz, width_factor, source)


#: Database used by ``ESTIMATORS["fuzzy_trained"]``, written by ``training.train_models``.
TRAINED_DATABASE_PATH = Path(__file__).with_name("models") / "fuzzy_trained.json"
#: Nearest models averaged by ``fuzzy_trained``: a trained database holds many crossings per
#: crossing time, and averaging a few of them reduces the scatter of a single match.
TRAINED_K_NEAREST = 5


@functools.cache
def _trained_db() -> FuzzyDatabase | None:
    # Read once on first use; None when no trained database is shipped.
    if not TRAINED_DATABASE_PATH.exists():
        return None
    return load_fuzzy_database(TRAINED_DATABASE_PATH)


def estimate_fuzzy_trained(samples_kg: np.ndarray, rate_hz: float) -> WeightEstimate:
    """Weigh one interval against the shipped trained database, 5 nearest models averaged.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.

    Returns
    -------
    WeightEstimate
        As ``estimate_fuzzy`` with method ``"fuzzy_trained"``; unweighable when no trained
        database is shipped.

    """
    db = _trained_db()
    if db is None:
        return WeightEstimate(
            None, None, "unweighable", "fuzzy_trained", f"no database at {TRAINED_DATABASE_PATH}"
        )
    return estimate_fuzzy(samples_kg, rate_hz, db, TRAINED_K_NEAREST, "fuzzy_trained")
