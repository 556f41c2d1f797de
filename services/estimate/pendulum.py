"""Pendulum model of cow locomotion (thesis section 6.1, eqs. 25-44) and its inverse use.

The walk is reduced to a point mass ``M`` (the body) on a rigid stance bar (the diagonal pair of
legs on the ground, an inverted pendulum of angle ``theta``) and a free swing bar (the other pair,
a pendulum of angle ``phi`` hanging from the hip). Each bar has mass ``m`` and length ``l``; the
total mass is ``M + 2 m``, and both bars together weigh ``bar_fraction = 16 %`` of it (the
thesis: "the mass of the bars to be 16 % of total mass"), so ``m = 0.08 (M + 2 m)``.
Torques ``T1``, ``T2`` of a PD controller make the bars track ``theta_d = -A cos(w tau)``,
``phi_d = A cos(w tau)`` (eqs. 43-44,
``A = 10 deg``, ``tau`` the time since the step began). A step lasts half a period of the desired
angles (``pi / w``, from the left-most to the right-most position); then the legs switch: the
angles are exchanged (eqs. 39-40) and the angular velocities set to zero (eqs. 41-42, the kinetic
energy lost in the inelastic foot impact). The vertical ground reaction is eq. (36).

Where the printed equations were corrected, and why
----------------------------------------------------
* Eq. (37) has ``- 3/2 (g/l) sin(theta)``; the derivation from the potential energy (18) gives
  ``dE_P/dphi = m g l/2 sin(phi)``, and eq. (38), derived from the same substitution, already
  uses ``sin(phi)``. We use ``sin(phi)`` in both.
* Eq. (38) drops the ``T2`` term that substituting (37) into (25) produces,
  ``-3/2 cos(theta + phi) T2 / l**2`` inside the bracket; we keep it (``couple_t2=True``).
* The thesis's PD gains "10000 and -5000 for proportional and differential part" are read as
  ``T = 10000 (q_d - q) - 5000 dq/dt``: a negative gain on the measured rate is damping; a
  negative gain on the error rate would make the loop unstable.
* Eq. (32) sums only the bars' accelerations and omits the body's own vertical acceleration
  ``M d2(l cos theta)/dt2``. ``body_acceleration=False`` (default) reproduces (36) as printed;
  True adds that term (the physically complete reaction).

What a faithful implementation gives
------------------------------------
For 700 kg the thesis reports force amplitudes of about 10 / 40 / 130 kg at 0.5 / 1 / 1.5 rad/s
(Figs. 6.9-6.11). This implementation gives about 44 / 2.6 / 4 kg. At 0.5 rad/s a step lasts
6.3 s and the PD loop (stiffness 10000 N m/rad against a gravity stiffness of
``g l (3/2 m + M)`` = 6600 N m/rad) cannot hold the inverted pendulum: the stance bar sags to
about 20 deg and the force dips. At 1 and 1.5 rad/s, with A = 10 deg, the bars' accelerations
are below 0.1 g, and with ``m`` = 56 kg the inertial terms of (36) are a few kg; even the body's
own acceleration (``body_acceleration=True``) adds only about ``M l A**2 w**2 / g`` = 2 kg at
1 rad/s. The thesis's ~``w**2`` growth to 40 and 130 kg therefore cannot come from eqs. (36)-(44)
with the printed parameters; it needs unprinted gains or units. The force does oscillate at twice
the bar frequency with one period per step, as the thesis says, and averages to the total
weight; ``tests/estimate/test_pendulum.py`` pins what this implementation gives.

Inverse use (section 6.1.2): the normalised response ``r(t; w) = F_N(t) / (g M_total) - 1`` is
precomputed on a grid of frequencies and cached; a crossing is fitted by total mass, frequency
and phase (least squares, linear in the mass for a given shape) which is fast enough for every
crossing.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from services.estimate._base import (
    STATUS_LOW_CONFIDENCE,
    STATUS_OK,
    WeightEstimate,
    effective_sample_count,
    prepare,
)

G = 9.81


@dataclass(frozen=True)
class PendulumParams:
    """Parameters of the simple pendulum model (thesis section 6.1.1).

    Attributes
    ----------
    total_mass_kg : float
        ``M + 2 m`` in kg, > 0.
    omega_rad_s : float
        Frequency ``w`` of the desired angles in rad/s, > 0.
    amplitude_deg : float
        ``A`` of eqs. (43)-(44) in degrees, in (0, 45).
    bar_fraction : float
        Mass of both bars as a fraction of the total mass (0.16), in (0, 1).
    length_m : float
        Bar length ``l`` in m, > 0.
    kp : float
        Proportional gain in N m / rad.
    kd : float
        Gain on the measured angular rate in N m s / rad (negative = damping).
    couple_t2 : bool
        Keep the ``T2`` term of eq. (38) that the printed equation drops.
    body_acceleration : bool
        Add the body's vertical acceleration to eq. (36).

    """

    total_mass_kg: float = 700.0
    omega_rad_s: float = 1.0
    amplitude_deg: float = 10.0
    bar_fraction: float = 0.16
    length_m: float = 1.0
    kp: float = 10000.0
    kd: float = -5000.0
    couple_t2: bool = True
    body_acceleration: bool = False

    def __post_init__(self) -> None:
        if not self.total_mass_kg > 0:
            raise ValueError(f"total_mass_kg must be > 0, got {self.total_mass_kg}")
        if not self.omega_rad_s > 0:
            raise ValueError(f"omega_rad_s must be > 0, got {self.omega_rad_s}")
        if not 0 < self.amplitude_deg < 45:
            raise ValueError(f"amplitude_deg must be in (0, 45), got {self.amplitude_deg}")
        if not 0 < self.bar_fraction < 1:
            raise ValueError(f"bar_fraction must be in (0, 1), got {self.bar_fraction}")
        if not self.length_m > 0:
            raise ValueError(f"length_m must be > 0, got {self.length_m}")

    @property
    def bar_mass_kg(self) -> float:
        """Mass ``m`` of one bar, kg."""
        return 0.5 * self.bar_fraction * self.total_mass_kg

    @property
    def body_mass_kg(self) -> float:
        """Point mass ``M``, kg."""
        return self.total_mass_kg - 2.0 * self.bar_mass_kg


def _accelerations(
    p: PendulumParams, y: np.ndarray, tau: float
) -> tuple[float, float]:
    """Angular accelerations from eqs. (38) then (37) under the PD torques."""
    th, dth, ph, dph = y
    m, big_m, l_ = p.bar_mass_kg, p.body_mass_kg, p.length_m
    a = np.deg2rad(p.amplitude_deg)
    w = p.omega_rad_s
    th_d = -a * np.cos(w * tau)  # eq. (43)
    ph_d = a * np.cos(w * tau)  # eq. (44)
    t1 = p.kp * (th_d - th) + p.kd * dth
    t2 = p.kp * (ph_d - ph) + p.kd * dph
    s, c = np.sin(th + ph), np.cos(th + ph)
    den = 4.0 / 3.0 * m + big_m - 0.75 * m * c * c
    brk = (
        -0.75 * dth * dth * m * s * c
        + 0.75 * G / l_ * m * c * np.sin(ph)
        + 0.5 * m * s * dph * dph
        + G / l_ * (1.5 * m + big_m) * np.sin(th)
        + t1 / l_**2
    )
    if p.couple_t2:
        brk -= 1.5 * c * t2 / l_**2
    ddth = brk / den  # eq. (38)
    ddph = (
        -1.5 * c * ddth
        + 1.5 * s * dth * dth
        - 1.5 * G / l_ * np.sin(ph)
        + 3.0 / (m * l_**2) * t2
    )  # eq. (37), sin(phi) as derived from (18)
    return float(ddth), float(ddph)


def _force_kg(p: PendulumParams, y: np.ndarray, ddth: float, ddph: float) -> float:
    """Vertical ground reaction of eq. (36) in kg (kgf)."""
    th, dth, ph, dph = y
    m, l_ = p.bar_mass_kg, p.length_m
    f = m * (
        -1.5 * l_ * np.cos(th) * dth**2
        - 1.5 * l_ * np.sin(th) * ddth
        + 0.5 * l_ * np.cos(ph) * dph**2
        + 0.5 * l_ * np.sin(ph) * ddph
    ) + G * p.total_mass_kg
    if p.body_acceleration:
        f += p.body_mass_kg * -l_ * (np.cos(th) * dth**2 + np.sin(th) * ddth)
    return float(f / G)


@dataclass(frozen=True)
class PendulumRun:
    """A simulated walk of the pendulum model.

    Attributes
    ----------
    t_s : numpy.ndarray, shape (n,)
        Time in s.
    force_kg : numpy.ndarray, shape (n,)
        Vertical ground reaction (eq. 36) in kg.
    theta_rad, phi_rad : numpy.ndarray, shape (n,)
        Bar angles in rad (after the leg switches).

    """

    t_s: np.ndarray
    force_kg: np.ndarray
    theta_rad: np.ndarray
    phi_rad: np.ndarray

    def amplitude_kg(self, skip_steps: int = 1, omega_rad_s: float | None = None) -> float:
        """Half the peak-to-peak force after the first ``skip_steps`` steps, kg."""
        if omega_rad_s is None:
            mask = np.ones(self.t_s.size, dtype=bool)
        else:
            mask = self.t_s >= skip_steps * np.pi / omega_rad_s
        f = self.force_kg[mask]
        return float(0.5 * (f.max() - f.min()))


def simulate(p: PendulumParams, n_steps: int = 6, rate_hz: float = 100.0) -> PendulumRun:
    """Integrate the model over ``n_steps`` steps with ``scipy.integrate.solve_ivp``.

    Parameters
    ----------
    p : PendulumParams
        Model parameters.
    n_steps : int, optional
        Number of steps (leg switches + 1), >= 1.
    rate_hz : float, optional
        Output sample rate in Hz.

    Returns
    -------
    PendulumRun
        Samples every ``1 / rate_hz`` s; at each switch the angles are exchanged and the rates
        zeroed (eqs. 39-42). The simulation starts at maximal extension (``theta = -A``,
        ``phi = A``), at rest.

    """
    from scipy.integrate import solve_ivp  # here: a slow import every command would pay

    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    a = np.deg2rad(p.amplitude_deg)
    step_s = np.pi / p.omega_rad_s
    y0 = np.array([-a, 0.0, a, 0.0])
    ts, fs, ths, phs = [], [], [], []
    n_per = int(round(step_s * rate_hz))
    for k in range(n_steps):
        tau = np.arange(n_per) / rate_hz

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            ddth, ddph = _accelerations(p, y, t)
            return np.array([y[1], ddth, y[3], ddph])

        sol = solve_ivp(
            rhs, (0.0, step_s), y0, t_eval=tau, rtol=1e-8, atol=1e-10, method="LSODA",
            dense_output=True,
        )
        ys = sol.y
        for i in range(tau.size):
            ddth, ddph = _accelerations(p, ys[:, i], tau[i])
            fs.append(_force_kg(p, ys[:, i], ddth, ddph))
        ts.append(k * step_s + tau)
        ths.append(ys[0])
        phs.append(ys[2])
        end = sol.sol(step_s)
        y0 = np.array([end[2], 0.0, end[0], 0.0])  # eqs. (39)-(42): switch legs, lose velocity
    return PendulumRun(np.concatenate(ts), np.array(fs), np.concatenate(ths), np.concatenate(phs))


# --- inverse use (section 6.1.2) ------------------------------------------------------------

#: Bar frequencies of the response grid, rad/s. The thesis simulated 0.5-1.5 rad/s, but a force
#: period of pi / w must also cover real steps of 0.3-1.2 s, hence the upper end.
GRID_OMEGA_RAD_S = np.geomspace(0.5, 12.0, 36)
#: Points per step of the normalised response (one step = one force period).
GRID_PHASES = 64
#: Reference total mass of the grid, kg (the thesis's example cow).
GRID_MASS_KG = 700.0


@dataclass(frozen=True)
class ResponseGrid:
    """Normalised steady-state force response of the model over one step.

    Attributes
    ----------
    omega_rad_s : numpy.ndarray, shape (k,)
        Bar frequencies, rad/s.
    shapes : numpy.ndarray, shape (k, GRID_PHASES)
        ``F_N / (g M_total) - 1`` over one step (period ``pi / w``), sampled at
        ``u = j / GRID_PHASES`` of the step, for ``M_total = GRID_MASS_KG``.

    """

    omega_rad_s: np.ndarray
    shapes: np.ndarray


def _build_grid() -> ResponseGrid:
    shapes = []
    for w in GRID_OMEGA_RAD_S:
        step_s = np.pi / w
        rate = GRID_PHASES / step_s
        run = simulate(PendulumParams(total_mass_kg=GRID_MASS_KG, omega_rad_s=float(w)), 3, rate)
        # The third step: the first starts from rest, after two switches the step has settled.
        f = run.force_kg[2 * GRID_PHASES : 3 * GRID_PHASES]
        shapes.append(f / GRID_MASS_KG - 1.0)
    return ResponseGrid(GRID_OMEGA_RAD_S.copy(), np.array(shapes))


@functools.cache
def _cached_grid() -> ResponseGrid:
    return _build_grid()


def response_grid(refresh: bool = False) -> ResponseGrid:
    """Return the normalised response grid, built on first use and cached for the process.

    Parameters
    ----------
    refresh : bool, optional
        Rebuild it (for benchmarking the build cost).

    Returns
    -------
    ResponseGrid
        The grid.

    """
    if refresh:
        _cached_grid.cache_clear()
    return _cached_grid()


@dataclass(frozen=True)
class PendulumFit:
    """Best match of the model response to one crossing.

    Attributes
    ----------
    weight_kg : float
        Fitted total mass, kg.
    omega_rad_s : float
        Fitted bar frequency, rad/s.
    phase : float
        Fitted step phase in [0, 1).
    amplitude_scale : float
        Fitted multiplier of the model's oscillation (1 when the amplitude is not free).
    rss_kg2 : float
        Residual sum of squares, kg^2.

    """

    weight_kg: float
    omega_rad_s: float
    phase: float
    amplitude_scale: float
    rss_kg2: float


def fit_pendulum(
    t_s: np.ndarray, force_kg: np.ndarray, free_amplitude: bool = True, n_phase: int = 32
) -> PendulumFit:
    """Fit total mass, bar frequency and phase of the model to a crossing (section 6.1.2).

    For each grid frequency and step phase the model force is ``M (1 + s r(t))``; with the
    amplitude free this is linear in ``(M, M s)`` and solved in closed form, otherwise ``s = 1``
    and it is linear in ``M``. The best (least squares) grid point is returned; with the amplitude
    free, a grid point whose fitted oscillation would swing wider than the samples do is replaced
    by the plain mean (no oscillation), and so is one that puts the mass outside the samples'
    range.

    The faithful model's oscillation is a few kg while measured ones are tens (see the module
    docstring), so by default the amplitude is free: the thesis adjusted its parameters to the
    measured mean maxima and minima before matching the curves (Fig. 6.12).

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Sample times, s.
    force_kg : numpy.ndarray, shape (n,)
        Force, kg.
    free_amplitude : bool, optional
        Fit a multiplier of the model's oscillation.
    n_phase : int, optional
        Step phases tried per frequency.

    Returns
    -------
    PendulumFit
        The best match.

    """
    grid = response_grid()
    y = np.asarray(force_kg, dtype=float)
    t = np.asarray(t_s, dtype=float)
    best: PendulumFit | None = None
    phases = np.arange(n_phase) / n_phase
    span = max(float(t[-1] - t[0]), 1e-3)
    y_lo, y_hi = float(y.min()), float(y.max())
    y_span = y_hi - y_lo
    # Scan the step frequency (w / pi, Hz) finely enough that the phase slips by under 1/8 of a
    # step over the interval; the shape is the grid's nearest in log frequency (it changes
    # slowly with w, while the fit is very sensitive to the frequency itself).
    lo, hi = grid.omega_rad_s[0] / np.pi, grid.omega_rad_s[-1] / np.pi
    f_steps = np.arange(lo, hi, 1.0 / (8.0 * span))
    log_grid = np.log(grid.omega_rad_s)
    for f_step in f_steps:
        w = float(np.pi * f_step)
        shape = grid.shapes[int(np.argmin(np.abs(log_grid - np.log(w))))]
        u = (t[None, :] * f_step + phases[:, None]) % 1.0
        r = np.interp(u.ravel(), np.arange(GRID_PHASES + 1) / GRID_PHASES, np.r_[shape, shape[0]])
        r = r.reshape(n_phase, t.size)
        if free_amplitude:
            # Normal equations of y = a + b r per phase, vectorised over phases.
            n = t.size
            sr, srr = r.sum(axis=1), (r * r).sum(axis=1)
            sy, sry = y.sum(), r @ y
            det = n * srr - sr * sr
            ok = det > 1e-12 * n * n
            a = np.where(ok, (srr * sy - sr * sry) / np.where(ok, det, 1.0), sy / n)
            b = np.where(ok, (n * sry - sr * sy) / np.where(ok, det, 1.0), 0.0)
            # The model may not swing wider than the force does, nor put the mass outside the
            # samples: on a short interval a large b fits the swing's slope and extrapolates the
            # level a = M (r = 0) far outside them.
            wide = (np.abs(b) * np.ptp(r, axis=1) > y_span) | (a < y_lo) | (a > y_hi)
            a, b = np.where(wide, sy / n, a), np.where(wide, 0.0, b)
            pred = a[:, None] + b[:, None] * r
        else:
            base = 1.0 + r
            a = (base @ y) / (base * base).sum(axis=1)
            b = a
            pred = a[:, None] * base
        rss = ((y[None, :] - pred) ** 2).sum(axis=1)
        i = int(np.argmin(rss))
        if best is None or rss[i] < best.rss_kg2:
            scale = float(b[i] / a[i]) if a[i] != 0 else 0.0
            best = PendulumFit(float(a[i]), float(w), float(phases[i]), scale, float(rss[i]))
    assert best is not None
    return best


def estimate_pendulum(samples_kg: np.ndarray, rate_hz: float) -> WeightEstimate:
    """Weigh one interval by fitting the pendulum model's response (section 6.1.2).

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.

    Returns
    -------
    WeightEstimate
        Fitted total mass; ``"low_confidence"`` when the interval is shorter than one fitted
        step. The uncertainty is the residual RMS over the square root of the effective number
        of independent residuals.

    """
    p = prepare(samples_kg, rate_hz, "pendulum")
    if isinstance(p, WeightEstimate):
        return p
    fit = fit_pendulum(p.t_s, p.force_kg)
    n = p.force_kg.size
    resid_rms = np.sqrt(fit.rss_kg2 / n)
    sem = float(resid_rms / np.sqrt(max(effective_sample_count(p.force_kg - fit.weight_kg), 1.0)))
    steps = p.duration_s * fit.omega_rad_s / np.pi
    if steps < 1.0:
        return WeightEstimate(
            fit.weight_kg, sem, STATUS_LOW_CONFIDENCE, "pendulum", f"{steps:.2f} steps < 1"
        )
    return WeightEstimate(fit.weight_kg, sem, STATUS_OK, "pendulum")
