"""Seeded simulator of cows walking over the platform scale, with exact ground truth.

The simulator produces what the load cells and the RFID reader of the walk-through scale report
(thesis §4.1) together with the truth an estimator is scored against: who crossed, her weight, and
the exact time intervals in which she stood alone with all four legs on the platform.

Model
-----
**Gait clock.** Each cow walks along the alley (x, m; the platform spans ``[0, platform_length_m]``)
in a lateral-sequence walk LH, LF, RH, RF: the legs touch down at phases 0, 1/4, 1/2, 3/4 of the
stride period ``T``.  Her motion is written in a private *gait clock* ``tau`` (s) in which she walks
steadily at ``speed_m_s``: the front-leg reference point is at ``x = v * tau`` and the hind one
``leg_spacing_m`` behind it.  Real time maps to the gait clock through a continuous piecewise
linear *warp* ``tau(t)`` of slope 1 (walking), 0 (standing still) or ``-backoff_speed_ratio``
(backing off), so stops and backing off are exact rewinds/pauses of the same gait.

**Hoof placements.**  Leg ``j`` touches down at ``tau = T (k + phi_j + phi0)`` (``k`` integer,
``phi0`` a per-cow random phase) and lifts off ``beta T`` later; the hoof is placed where the
shoulder/hip is at mid-stance.  A stance loads the platform iff its placement lies in
``[0, platform_length_m]``.  A leg is *on* the platform from the touchdown of its first placement
on the platform to the lift-off of its last one; a cow *touches* the platform while any leg is on.
She carries her *whole weight* on the platform ("2" in thesis §5.2) from the lift-off of the last
off-platform stance before the platform to the touchdown of the first off-platform stance after it
(all four legs on and/or above the platform, thesis §4.1); otherwise, when touching, she is "1"
(one pair of legs, front when stepping on, hind when stepping off).

**Vertical force per leg** (Alexander's model, thesis §2.2), for ``u`` the time since touchdown
and ``s = u - beta T / 2`` the time from mid-stance::

    F_j(s) = share_j * m * 3 pi / (2 beta (3 + q))
             * [cos(pi s / (beta T)) - q cos(3 pi s / (beta T))]

with ``share`` = ``front_share / 2`` for each front leg and ``(1 - front_share) / 2`` for each
hind leg.  The integral over one stance is ``share_j m T``, so the sum over all four legs,
averaged over any whole stride, equals the body weight ``m`` exactly (thesis §2.2: "the vertical
component of force must equal body weight, when averaged over a complete stride").  Forces are in
kg (kgf), as the indicator reports them.  The duty factor falls and the shape factor rises with
speed, so the summed force oscillates more the faster the cow walks (thesis §4.3, Figure 4.8)::

    beta(v) = clip(duty_at_rest - duty_per_m_s * v, duty_min, 0.95)
    q(v)    = shape_q_at_rest + shape_q_per_m_s * v
    S(v)    = (stride_length_at_rest_m + stride_length_per_m_s * v) * (1 + sd * z)
    T(v)    = S(v) / v                                     (stride length m, period s)

where ``sd = stride_length_sd_frac`` and ``z`` is a per-cow standard normal clipped to +-2 (a
perfectly periodic gait would quantise the alone durations to a few values).

While a cow stands still every leg that is on the platform carries its static share
(``share_j m``) plus a slow weight-shifting sway; the change from the frozen walking force to the
static one is blended over ``stop_blend_s``.

**Heel strike.**  Every touchdown on the platform adds a zero-mean transient
``A sin(2 pi u / heel_strike_s)`` for ``0 <= u < heel_strike_s``, ``A = heel_strike_frac *
share_j * m * v^2``: impacts grow with speed but do not bias the stride average.

**Platform and load cells.**  The summed force drives a second-order platform
``H(s) = w^2 / (s^2 + 2 zeta w s + w^2)``, ``w = 2 pi ringing_hz``, ``zeta = ringing_damping``
(unit DC gain, discretised with a zero-order hold), which rings at each load step.  The indicator
adds white noise ``noise_kg`` (standard deviation) and a zero drift
``zero_offset_kg + drift_kg_per_h * t / 3600`` with a random sign.

**Herd traffic.**  Cows leave the parlour in groups of ``group_size``, released every
``group_interval_s``.  Within a group each cow either follows after an empty gap
(``gap_min_s``-``gap_max_s`` of empty platform), or, with probability ``p_crowded``, steps on
before the previous cow has left, in one of the four sequences of thesis §5.2 chosen uniformly::

    "2-2+1-1+1-1-2", "2-2+1-1+1-1+2-2", "2-1-1+1-1-2", "2-1-1+1-1+2-2"

A following cow walks no faster than the one in front (``follower_speed_ratio_min``-1 times her
speed) and keeps at least ``min_gap_m`` between her front hooves and the leader's hind hooves, so
at most two cows touch the platform at once; the first cow of a group, and a cow after one that
stopped or backed off, never crowds.  The follower's gait is sampled and her start time drawn
uniformly among the times that give the chosen sequence (the event order is linear in it); when
no sampled gait allows the sequence she follows after an empty gap instead.

With probability ``p_unweighable`` she follows so tightly that she steps on before the leader
carries her whole weight, so the leader is never alone with four legs (her ``alone_full_s`` is
empty).  The thesis's scale was built to prevent this (§4.1: "there was always a moment when each
cow was alone"), and with hooves in single file it cannot happen, so the tailgater is a heifer
pushing her chest into the leader's rump with her front hooves stepping between the leader's hind
ones: only the shoulder-to-hip gap ``tight_gap_m`` is kept, and she does not overtake (the leader
leaves before the follower's own whole-weight time ends).  Her stage string then starts
``"1-1+1-2+1-..."``.

Independently a cow that does not crowd may stop on the platform (``p_stop``,
``stop_min_s``-``stop_max_s`` standing with all four legs on) or step on with her front legs and
back off before crossing (``p_backoff``).

**RFID.**  The ear tag is ``head_offset_m`` ahead of the front hooves; it is read when it passes
the antenna at ``antenna_x_m`` (about mid-platform, i.e. when her front legs are on, thesis §4.1),
after a reader latency uniform in ``[0, read_latency_max_s]``.  A read is missed with
probability ``p_missed_read``; with probability ``p_repeated_read`` it is repeated one or two
more times, each ``repeat_delay_min_s``-``repeat_delay_max_s`` after the previous read.  A cow
that backs off after her tag passed the antenna is read again on her second approach.

**Truth.**  ``alone_full_s`` is computed exactly from the leg on/off times and the warp, never from
the signal: the cow's whole-weight intervals minus every other cow's touching intervals.  Inside
it every hoof on the ground is on the platform, so the force is the sum of her four leg forces and
its average over whole strides is her weight.  It starts while the last hind hoof swings from the
floor onto the platform and ends when the first front hoof lands beyond it, so it is up to
``2 S (1 - beta)`` longer than "every leg's current placement is on the platform".

Measured with the defaults (``simulate_crossing`` seeds 0-29, as in
``tests/acquire/test_simulator.py``): a 762 kg cow reads about 732-778 kg at 0.2 m/s and
640-895 kg at 0.7-0.8 m/s (thesis §4.3: 725-775 and 630-865); the whole-stride mean while alone
is within 0.15 % of the weight (noise, drift, heel strikes and ringing included); alone with four
legs lasts 2.6-5.1 s (median 3.8 s) at 0.2 m/s and 0.5-1.1 s (median 0.9 s) at 1.0 m/s.  A 24 h
session (1152 cows at 100 Hz, 8.6 M samples) takes about 3 s on one core.

All times in :class:`CowTruth` and :class:`SimSession` are seconds from sample 0 unless named
``*_ns``.  Randomness comes only from ``np.random.default_rng(seed)``: same seed, same output.

References
----------
Thesis §2.2 (Alexander's vertical force model), §4.1 (scale, antenna), §4.2-4.3 (crossing stages,
velocity and oscillation), §5.2 (the four crowded sequences).

"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from scipy import signal

__all__ = [
    "CROWDED_SEQUENCES",
    "CowTruth",
    "SimParams",
    "SimSession",
    "duty_factor",
    "make_herd",
    "simulate_crossing",
    "simulate_session",
    "stride_period_s",
]

#: The four crowded sequences of thesis §5.2, stages joined by "-".
CROWDED_SEQUENCES: tuple[str, ...] = (
    "2-2+1-1+1-1-2",
    "2-2+1-1+1-1+2-2",
    "2-1-1+1-1-2",
    "2-1-1+1-1+2-2",
)

# Lateral-sequence walk: touchdown phase of LH, LF, RH, RF as a fraction of the stride.
_PHASES = np.array([0.0, 0.25, 0.5, 0.75])
_IS_FRONT = np.array([False, True, False, True])


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True)
class SimParams:
    """Parameters of the crossing simulator (see the module docstring for the model).

    Attributes
    ----------
    rate_hz : float
        Load-cell sample rate, Hz (thesis §4.1: 100 Hz).  Default 100.
    platform_length_m : float
        Platform length along the walk, m (thesis §4.1: 2.3 m).  Default 2.3.
    antenna_x_m : float
        Position of the RFID antenna from the platform entrance, m.  Default 1.15 (mid-platform).
    head_offset_m : float
        Distance of the ear tag ahead of the front hooves, m.  Default 0.6.
    read_latency_max_s : float
        Reader latency is uniform in ``[0, read_latency_max_s]``, s.  Default 0.2.
    leg_spacing_m : float
        Mean front-to-hind hoof spacing, m.  Default 1.3.
    leg_spacing_sd_m : float
        Between-cow standard deviation of the leg spacing, m (clipped to +-2 sd).  Default 0.04.
    front_share : float
        Fraction of body weight carried by the front legs, averaged over a stride.  Default 0.55.
    speed_min_m_s, speed_max_m_s : float
        Walking speeds are uniform in this range, m/s.  Defaults 0.2 and 1.0 (alone with four
        legs for about 5 s down to 0.8 s, thesis §4.3).
    stride_length_at_rest_m : float
        Stride length extrapolated to zero speed, m.  Default 0.45.
    stride_length_per_m_s : float
        Increase of stride length with speed, m per m/s.  Default 0.5.
    stride_length_sd_frac : float
        Between-cow relative standard deviation of the stride length at a given speed (clipped to
        +-2 sd, must stay below 0.25); it spreads the alone-with-four-legs durations, which a
        perfectly periodic gait would quantise.  Default 0.06.
    duty_at_rest : float
        Duty factor extrapolated to zero speed.  Default 0.94.
    duty_per_m_s : float
        Decrease of duty factor with speed, per m/s.  Default 0.22.
    duty_min : float
        Lower bound of the duty factor (a walk keeps >= 2 hooves down).  Default 0.6.
    shape_q_at_rest : float
        Alexander's shape factor ``q`` at zero speed.  Default -0.05.
    shape_q_per_m_s : float
        Increase of ``q`` with speed, per m/s.  Default 0.45.
    heel_strike_frac : float
        Heel-strike amplitude as a fraction of the leg's static load per (m/s)^2 of speed (the
        impact grows with the kinetic energy of the hoof).  Default 0.4.
    heel_strike_s : float
        Duration of a heel-strike transient, s.  Default 0.04.
    noise_kg : float
        Standard deviation of white load-cell noise, kg.  Default 0.5.
    ringing_hz : float
        Natural frequency of the platform, Hz (must be below ``rate_hz / 2``).  Default 15.
    ringing_damping : float
        Damping ratio of the platform, in (0, 1).  Default 0.08.
    drift_kg_per_h : float
        Magnitude of the linear zero drift, kg/h (sign drawn at random).  Default 0.5.
    zero_offset_kg : float
        Zero offset of the empty platform at sample 0, kg.  Default 0.
    sway_frac : float
        Amplitude of the weight-shifting sway of a standing cow, fraction of her load.
        Default 0.005.
    sway_hz : float
        Frequency of that sway, Hz.  Default 0.4.
    stop_blend_s : float
        Time to blend from walking to standing force and back, s.  Default 0.25.
    p_crowded : float
        Probability that a cow steps on before the previous one has left.  Default 0.4.
    p_unweighable : float
        Probability that a cow follows so tightly that the previous one is never alone with four
        legs (takes precedence over ``p_crowded``).  Default 0.02.
    p_stop : float
        Probability that a cow walking alone stops on the platform.  Default 0.05.
    stop_min_s, stop_max_s : float
        Standing time of a stopping cow, s.  Defaults 2 and 8.
    p_backoff : float
        Probability that a cow walking alone steps on with her front legs and backs off first.
        Default 0.03.
    backoff_speed_ratio : float
        Backing speed as a fraction of her walking speed.  Default 0.6.
    backoff_wait_min_s, backoff_wait_max_s : float
        Time she waits off the platform before crossing, s.  Defaults 1 and 4.
    p_missed_read : float
        Probability that the RFID read of a cow is missed.  Default 0.03.
    p_repeated_read : float
        Probability that a read is repeated (one or two extra reads).  Default 0.1.
    repeat_delay_min_s, repeat_delay_max_s : float
        Delay between repeated reads, s.  Defaults 0.1 and 1.
    gap_min_s, gap_max_s : float
        Empty-platform time between two cows that do not crowd, s.  Defaults 0.5 and 6.
    min_gap_m : float
        Least distance between a follower's front hooves and the leader's hind hooves, m.
        Default 0.3.
    tight_gap_m : float
        That distance for an unweighable (tightly following) pair, m.  Default 0.1.
    follower_speed_ratio_min : float
        A crowding follower walks at this to 1 times the leader's speed.  Default 0.7.
    min_alone_s : float
        Least alone-with-four-legs time kept for each cow of a crowded (not unweighable) pair, s.
        Default 0.3.
    group_size : int
        Cows released from the parlour at once (thesis §4.1: at most 12).  Default 12.
    group_interval_s : float
        Time between group releases, s.  Default 900.
    lead_in_s, lead_out_s : float
        Empty platform before the first and after the last cow, s.  Defaults 5 and 5.

    """

    rate_hz: float = 100.0
    platform_length_m: float = 2.3
    antenna_x_m: float = 1.15
    head_offset_m: float = 0.6
    read_latency_max_s: float = 0.2
    leg_spacing_m: float = 1.3
    leg_spacing_sd_m: float = 0.04
    front_share: float = 0.55
    speed_min_m_s: float = 0.2
    speed_max_m_s: float = 1.0
    stride_length_at_rest_m: float = 0.45
    stride_length_per_m_s: float = 0.5
    stride_length_sd_frac: float = 0.06
    duty_at_rest: float = 0.94
    duty_per_m_s: float = 0.22
    duty_min: float = 0.6
    shape_q_at_rest: float = -0.05
    shape_q_per_m_s: float = 0.45
    heel_strike_frac: float = 0.4
    heel_strike_s: float = 0.04
    noise_kg: float = 0.5
    ringing_hz: float = 15.0
    ringing_damping: float = 0.08
    drift_kg_per_h: float = 0.5
    zero_offset_kg: float = 0.0
    sway_frac: float = 0.005
    sway_hz: float = 0.4
    stop_blend_s: float = 0.25
    p_crowded: float = 0.4
    p_unweighable: float = 0.02
    p_stop: float = 0.05
    stop_min_s: float = 2.0
    stop_max_s: float = 8.0
    p_backoff: float = 0.03
    backoff_speed_ratio: float = 0.6
    backoff_wait_min_s: float = 1.0
    backoff_wait_max_s: float = 4.0
    p_missed_read: float = 0.03
    p_repeated_read: float = 0.1
    repeat_delay_min_s: float = 0.1
    repeat_delay_max_s: float = 1.0
    gap_min_s: float = 0.5
    gap_max_s: float = 6.0
    min_gap_m: float = 0.3
    tight_gap_m: float = 0.1
    follower_speed_ratio_min: float = 0.7
    min_alone_s: float = 0.3
    group_size: int = 12
    group_interval_s: float = 900.0
    lead_in_s: float = 5.0
    lead_out_s: float = 5.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            _check(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                f"SimParams.{f.name} must be a finite number, got {v!r}",
            )
        positive = (
            "rate_hz", "platform_length_m", "leg_spacing_m", "speed_min_m_s", "heel_strike_s",
            "ringing_hz", "stop_blend_s", "backoff_speed_ratio", "group_interval_s",
            "stride_length_at_rest_m",
        )
        for name in positive:
            v = getattr(self, name)
            _check(v > 0, f"SimParams.{name} must be > 0, got {v}")
        non_negative = (
            "antenna_x_m", "head_offset_m", "read_latency_max_s", "leg_spacing_sd_m",
            "stride_length_per_m_s", "stride_length_sd_frac", "duty_per_m_s", "heel_strike_frac", "noise_kg",
            "drift_kg_per_h", "sway_frac", "sway_hz", "stop_min_s", "backoff_wait_min_s",
            "repeat_delay_min_s", "gap_min_s", "tight_gap_m", "min_alone_s", "lead_in_s",
            "lead_out_s",
        )
        for name in non_negative:
            v = getattr(self, name)
            _check(v >= 0, f"SimParams.{name} must be >= 0, got {v}")
        for name in (
            "p_crowded", "p_unweighable", "p_stop", "p_backoff", "p_missed_read", "p_repeated_read",
        ):
            p = getattr(self, name)
            _check(0.0 <= p <= 1.0, f"SimParams.{name} must be in [0, 1], got {p}")
        _check(self.p_stop + self.p_backoff <= 1.0,
               f"SimParams.p_stop + p_backoff must be <= 1, got {self.p_stop + self.p_backoff}")
        _check(self.p_crowded + self.p_unweighable <= 1.0,
               "SimParams.p_crowded + p_unweighable must be <= 1, got "
               f"{self.p_crowded + self.p_unweighable}")
        for lo, hi in (
            ("speed_min_m_s", "speed_max_m_s"), ("stop_min_s", "stop_max_s"),
            ("backoff_wait_min_s", "backoff_wait_max_s"),
            ("repeat_delay_min_s", "repeat_delay_max_s"), ("gap_min_s", "gap_max_s"),
            ("tight_gap_m", "min_gap_m"),
        ):
            _check(getattr(self, lo) <= getattr(self, hi),
                   f"SimParams.{lo} ({getattr(self, lo)}) must be <= {hi} ({getattr(self, hi)})")
        _check(self.antenna_x_m <= self.platform_length_m,
               f"SimParams.antenna_x_m ({self.antenna_x_m}) must lie on the platform "
               f"[0, {self.platform_length_m}]")
        _check(self.leg_spacing_m + 2 * self.leg_spacing_sd_m < self.platform_length_m,
               f"SimParams.leg_spacing_m + 2 leg_spacing_sd_m ({self.leg_spacing_m} + "
               f"2*{self.leg_spacing_sd_m}) must be < platform_length_m ({self.platform_length_m}),"
               " or no cow fits on the platform")
        _check(self.stride_length_sd_frac < 0.25,
               f"SimParams.stride_length_sd_frac must be < 0.25, got {self.stride_length_sd_frac}")
        _check(0.0 < self.front_share < 1.0,
               f"SimParams.front_share must be in (0, 1), got {self.front_share}")
        _check(0.5 < self.duty_min <= self.duty_at_rest < 1.0,
               "SimParams needs 0.5 < duty_min <= duty_at_rest < 1 (a walk), got "
               f"duty_min={self.duty_min}, duty_at_rest={self.duty_at_rest}")
        q_max = self.shape_q_at_rest + self.shape_q_per_m_s * self.speed_max_m_s
        _check(-1.0 / 9.0 <= self.shape_q_at_rest and q_max <= 1.0,
               "SimParams shape factor q must stay in [-1/9, 1] over the speed range (the stance "
               f"force would turn negative), got q from {self.shape_q_at_rest} to {q_max}")
        _check(self.ringing_hz < self.rate_hz / 2,
               f"SimParams.ringing_hz ({self.ringing_hz}) must be below the Nyquist frequency "
               f"rate_hz/2 ({self.rate_hz / 2})")
        _check(0.0 < self.ringing_damping < 1.0,
               f"SimParams.ringing_damping must be in (0, 1), got {self.ringing_damping}")
        _check(self.heel_strike_s * self.rate_hz >= 2.0,
               f"SimParams.heel_strike_s ({self.heel_strike_s}) must span >= 2 samples at "
               f"rate_hz={self.rate_hz}")
        _check(self.backoff_speed_ratio <= 1.0,
               f"SimParams.backoff_speed_ratio must be in (0, 1], got {self.backoff_speed_ratio}")
        _check(0.0 < self.follower_speed_ratio_min <= 1.0,
               "SimParams.follower_speed_ratio_min must be in (0, 1], got "
               f"{self.follower_speed_ratio_min}")
        _check(isinstance(self.group_size, int) and self.group_size >= 1,
               f"SimParams.group_size must be an int >= 1, got {self.group_size!r}")


@dataclass(frozen=True)
class CowTruth:
    """Ground truth of one cow's crossing.

    Times are seconds from sample 0 of the session; intervals are closed ``(start, end)`` pairs,
    sorted and disjoint.

    Attributes
    ----------
    tag : str
        15-digit ISO 11784 tag, e.g. ``"982000001088420"``.
    weight_kg : float
        True body weight, kg.
    t_on_s : float
        First hoof on the platform, s.
    t_off_s : float
        Last hoof off the platform, s.
    alone_full_s : tuple of (float, float)
        Intervals in which she alone carries her whole weight on the platform (all four legs on or
        above it, no other cow touching it).  Empty: she is never alone with four legs
        (unweighable).
    kind : str
        ``"single"`` (alone on the platform), ``"crowded"`` (shares the platform with a neighbour
        but has a moment alone), ``"unweighable"`` (never alone with four legs), ``"stop"`` (stood
        still on the platform), ``"backoff"`` (stepped on with her front legs and backed off before
        crossing).
    sequence : str or None
        When she stepped on before the previous cow left: the stage sequence of thesis §5.2 from
        the previous cow's last alone "2" to her own first alone "2", stages joined by ``"-"``
        (one of :data:`CROWDED_SEQUENCES` for a regular crowded pair).  ``None`` otherwise.
    speed_m_s : float
        Her walking speed, m/s.
    tag_read_times_s : tuple of float
        Times at which the reader reported her tag, s; empty when missed, 2+ when repeated.
    stride_period_s : float
        Her stride period ``T`` while walking, s.  The summed leg force repeats every ``T / 2``
        (the two front and the two hind legs are half a stride apart), so the gait's
        fundamental in the force is ``2 / T`` Hz.

    """

    tag: str
    weight_kg: float
    t_on_s: float
    t_off_s: float
    alone_full_s: tuple[tuple[float, float], ...]
    kind: str
    sequence: str | None
    speed_m_s: float
    tag_read_times_s: tuple[float, ...]
    stride_period_s: float = math.nan


@dataclass(frozen=True)
class SimSession:
    """A simulated recording: force samples, RFID reads and the truth.

    Attributes
    ----------
    rate_hz : float
        Sample rate, Hz.
    t0_ns : int
        Epoch time of sample 0, ns.
    force_kg : numpy.ndarray
        Shape ``(n,)``, float64: what the load cells report, kg.  Sample ``i`` is at
        ``i / rate_hz`` s.
    tag_t_s : numpy.ndarray
        Shape ``(m,)``, float64, sorted: time of each RFID read, s from sample 0.
    tag_ids : tuple of str
        Length ``m``: the tag read at each time.
    cows : tuple of CowTruth
        The crossings, in crossing order.

    """

    rate_hz: float
    t0_ns: int
    force_kg: np.ndarray
    tag_t_s: np.ndarray
    tag_ids: tuple[str, ...]
    cows: tuple[CowTruth, ...]

    @property
    def t_ns(self) -> np.ndarray:
        """Epoch time of each sample, ns; shape ``(n,)``, int64."""
        step = 1e9 / self.rate_hz
        return self.t0_ns + np.round(np.arange(self.force_kg.size) * step).astype(np.int64)

    @property
    def t_s(self) -> np.ndarray:
        """Time of each sample from sample 0, s; shape ``(n,)``, float64."""
        return np.arange(self.force_kg.size) / self.rate_hz


# --------------------------------------------------------------------------- gait laws


def duty_factor(speed_m_s: float, params: SimParams = SimParams()) -> float:
    """Duty factor ``beta`` (fraction of the stride a hoof is down) at a speed.

    Parameters
    ----------
    speed_m_s : float
        Walking speed, m/s, > 0.
    params : SimParams
        Simulator parameters.

    Returns
    -------
    float
        ``clip(duty_at_rest - duty_per_m_s * v, duty_min, 0.95)``.

    """
    return float(np.clip(params.duty_at_rest - params.duty_per_m_s * speed_m_s,
                         params.duty_min, 0.95))


def stride_period_s(speed_m_s: float, params: SimParams = SimParams()) -> float:
    """Stride period ``T`` (s) at a walking speed: stride length over speed.

    Parameters
    ----------
    speed_m_s : float
        Walking speed, m/s, > 0.
    params : SimParams
        Simulator parameters.

    Returns
    -------
    float
        ``(stride_length_at_rest_m + stride_length_per_m_s * v) / v``, s.  The sum of the four
        leg forces averaged over any whole multiple of ``T / 2`` equals the body weight.

    Raises
    ------
    ValueError
        If ``speed_m_s <= 0``.

    """
    _check(speed_m_s > 0, f"speed_m_s must be > 0, got {speed_m_s}")
    return (params.stride_length_at_rest_m + params.stride_length_per_m_s * speed_m_s) / speed_m_s


# --------------------------------------------------------------------------- intervals


def _merge(iv: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(iv):
        if b < a:
            continue
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _subtract(
    iv: list[tuple[float, float]], cut: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    res = list(iv)
    for c0, c1 in _merge(cut):
        nxt = []
        for a, b in res:
            if c1 <= a or c0 >= b:
                nxt.append((a, b))
                continue
            if a < c0:
                nxt.append((a, c0))
            if c1 < b:
                nxt.append((c1, b))
        res = nxt
    return [(a, b) for a, b in res if b > a]


def _overlaps(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> bool:
    return any(x0 < y1 and y0 < x1 for x0, x1 in a for y0, y1 in b)


# --------------------------------------------------------------------------- one cow


@dataclass(frozen=True)
class _Gait:
    """Kinematics of one cow in her gait clock ``tau`` (s); ``x = v tau`` is her front hooves."""

    weight_kg: float
    v: float
    period: float
    beta: float
    q: float
    phi0: float
    spacing: float
    front_share: float
    k_first: np.ndarray = field(repr=False)
    k_last: np.ndarray = field(repr=False)

    @staticmethod
    def make(
        weight_kg: float, v: float, phi0: float, spacing: float, p: SimParams,
        stride_factor: float = 1.0,
    ) -> _Gait:
        period = stride_period_s(v, p) * stride_factor
        beta = duty_factor(v, p)
        q = p.shape_q_at_rest + p.shape_q_per_m_s * v
        offs = np.where(_IS_FRONT, 0.0, spacing)
        # placement x_k = v (T (k + phase) + beta T / 2) - off; solve 0 <= x_k <= L for k.
        base = _PHASES + phi0 + beta / 2
        k_first = np.ceil(offs / (v * period) - base - 1e-12).astype(np.int64)
        k_last = np.floor((p.platform_length_m + offs) / (v * period) - base + 1e-12)
        k_last = k_last.astype(np.int64)
        return _Gait(weight_kg, v, period, beta, q, phi0, spacing, p.front_share, k_first, k_last)

    @property
    def shares(self) -> np.ndarray:
        return np.where(_IS_FRONT, self.front_share / 2, (1 - self.front_share) / 2)

    def td(self, k: np.ndarray) -> np.ndarray:
        """Touchdown gait time of stance ``k`` of each leg, shape (4,)."""
        return self.period * (k + _PHASES + self.phi0)

    def lo(self, k: np.ndarray) -> np.ndarray:
        return self.td(k) + self.beta * self.period

    @property
    def leg_on(self) -> tuple[np.ndarray, np.ndarray]:
        """Per leg, gait-time interval from first on-platform touchdown to last lift-off."""
        return self.td(self.k_first), self.lo(self.k_last)

    @property
    def touching(self) -> tuple[float, float]:
        a, b = self.leg_on
        return float(a.min()), float(b.max())

    @property
    def full(self) -> tuple[float, float]:
        """Gait-time interval with no hoof on the ground off the platform (may be empty)."""
        return float(self.lo(self.k_first - 1).max()), float(self.td(self.k_last + 1).min())

    @property
    def standable(self) -> tuple[float, float]:
        """Gait-time interval in which, stopping, she would stand with all four hooves on.

        From the start of her whole-weight interval (the last hind hoof is swinging onto the
        platform) to the first lift-off of a front hoof that would next land beyond it.
        """
        return float(self.lo(self.k_first - 1).max()), float(self.lo(self.k_last).min())

    def force(self, tau: np.ndarray) -> np.ndarray:
        """Sum of the on-platform leg forces (Alexander's model, thesis §2.2), kg."""
        out = np.zeros_like(tau)
        st = self.beta * self.period
        amp = 3 * np.pi / (2 * self.beta * (3 + self.q)) * self.weight_kg
        for j in range(4):
            ph = _PHASES[j] + self.phi0
            k = np.floor(tau / self.period - ph)
            u = tau - self.period * (k + ph)
            on = (k >= self.k_first[j]) & (k <= self.k_last[j]) & (u < st)
            s = np.pi * (u[on] - st / 2) / st
            out[on] += self.shares[j] * amp * (np.cos(s) - self.q * np.cos(3 * s))
        return out

    def static_force(self, tau: float) -> float:
        """Force of the legs on the platform when she stands still at gait time ``tau``, kg.

        A standing cow has all four hooves down: a leg in swing puts its hoof down where its
        next stance would have been, so it loads the platform iff that placement is on it.
        """
        ph = _PHASES + self.phi0
        k = np.floor(tau / self.period - ph)
        swing = tau - self.period * (k + ph) >= self.beta * self.period
        k = k + swing
        on = (k >= self.k_first) & (k <= self.k_last)
        return float(self.weight_kg * self.shares[on].sum())


@dataclass(frozen=True)
class _Warp:
    """Piecewise linear map from cow-local real time (s) to gait time (s)."""

    t: np.ndarray
    tau: np.ndarray

    def __call__(self, tl: np.ndarray) -> np.ndarray:
        return np.interp(tl, self.t, self.tau)

    def preimage(self, a: float, b: float) -> list[tuple[float, float]]:
        """Local real-time intervals in which ``a <= tau(t) <= b``."""
        if b < a:
            return []
        out = []
        for t0, t1, u0, u1 in zip(self.t[:-1], self.t[1:], self.tau[:-1], self.tau[1:],
                                  strict=True):
            if u0 == u1:
                if a <= u0 <= b:
                    out.append((t0, t1))
                continue
            s0, s1 = ((a - u0) / (u1 - u0)), ((b - u0) / (u1 - u0))
            s0, s1 = max(min(s0, s1), 0.0), min(max(s0, s1), 1.0)
            if s0 <= s1:
                # exact knot times at the ends, so pieces of adjacent segments join in _merge
                out.append((t0 if s0 == 0.0 else t0 + s0 * (t1 - t0),
                            t1 if s1 == 1.0 else t0 + s1 * (t1 - t0)))
        return _merge(out)

    def crossings(self, u: float, forward: bool) -> list[float]:
        """Local times where the gait clock passes ``u`` forwards (or backwards)."""
        out = []
        for t0, t1, u0, u1 in zip(self.t[:-1], self.t[1:], self.tau[:-1], self.tau[1:],
                                  strict=True):
            if forward and u0 <= u < u1 or not forward and u1 < u <= u0:
                out.append(t0 + (u - u0) / (u1 - u0) * (t1 - t0))
        return out

    def stops(self) -> list[tuple[float, float, float]]:
        """``(t_start, t_end, tau)`` of every standing-still segment."""
        return [(t0, t1, u0) for t0, t1, u0, u1 in
                zip(self.t[:-1], self.t[1:], self.tau[:-1], self.tau[1:], strict=True)
                if u0 == u1]


@dataclass
class _Cow:
    """A scheduled cow: gait, warp and absolute offset ``t_c`` (session s of local time 0)."""

    tag: str
    gait: _Gait
    warp: _Warp
    t_c: float
    kind: str
    sequence: str | None = None
    reads: tuple[float, ...] = ()

    def abs_iv(self, iv: list[tuple[float, float]]) -> list[tuple[float, float]]:
        return [(a + self.t_c, b + self.t_c) for a, b in iv]

    @property
    def touching(self) -> list[tuple[float, float]]:
        return self.abs_iv(self.warp.preimage(*self.gait.touching))

    @property
    def full(self) -> list[tuple[float, float]]:
        return self.abs_iv(self.warp.preimage(*self.gait.full))


def _plain_warp(g: _Gait, margin_s: float = 2.0) -> _Warp:
    """Steady walking: local time = gait time, over the touching span plus a margin."""
    a, b = g.touching
    return _Warp(np.array([a - margin_s, b + margin_s]), np.array([a - margin_s, b + margin_s]))


def _stop_warp(g: _Gait, stop_s: float, rng: np.random.Generator) -> _Warp:
    a, b = g.touching
    f0, f1 = g.standable
    u = f0 + (f1 - f0) * rng.uniform(0.3, 0.7)
    return _Warp(np.array([a - 2, u, u + stop_s, b + 2 + stop_s]),
                 np.array([a - 2, u, u, b + 2]))


def _backoff_warp(g: _Gait, p: SimParams, rng: np.random.Generator) -> _Warp:
    a, b = g.touching
    front_on = float(g.leg_on[0][_IS_FRONT].max())
    # She backs off somewhere between having both front hooves on and (almost) her whole weight:
    # deep enough and her tag passes the antenna, so she is read on both approaches.
    u_lo = front_on + 0.2 * g.period * g.beta
    u_hi = a + 0.9 * (g.full[0] - a)
    u_lo = min(u_lo, 0.5 * (a + g.full[0]))
    u_in = rng.uniform(u_lo, max(u_hi, u_lo))
    pause1 = rng.uniform(0.3, 1.0)
    u_out = a - rng.uniform(0.3, 1.0)
    back_s = (u_in - u_out) / p.backoff_speed_ratio
    wait = rng.uniform(p.backoff_wait_min_s, p.backoff_wait_max_s)
    t = [a - 2, u_in]
    t += [t[-1] + pause1, t[-1] + pause1 + back_s]
    t += [t[-1] + wait]
    t += [t[-1] + (b + 2 - u_out)]
    tau = [a - 2, u_in, u_in, u_out, u_out, b + 2]
    return _Warp(np.array(t), np.array(tau))


def _sample_gait(weight: float, v: float, p: SimParams, rng: np.random.Generator) -> _Gait:
    z = np.clip(rng.standard_normal(2), -2.0, 2.0)
    spacing = p.leg_spacing_m + p.leg_spacing_sd_m * float(z[0])
    stride_factor = 1.0 + p.stride_length_sd_frac * float(z[1])
    return _Gait.make(weight, v, float(rng.uniform()), spacing, p, stride_factor)


# --------------------------------------------------------------------------- scheduling


def _stage_sequence(a: _Cow, b: _Cow) -> str:
    """Stage string of thesis §5.2 between ``a``'s last alone "2" and ``b``'s first alone "2"."""
    ivs = [a.touching, a.full, b.touching, b.full]
    edges = sorted({x for iv in ivs for seg in iv for x in seg})
    states: list[tuple[int, ...]] = []
    for e0, e1 in zip(edges[:-1], edges[1:], strict=True):
        m = 0.5 * (e0 + e1)
        st = []
        for tch, full in ((ivs[0], ivs[1]), (ivs[2], ivs[3])):
            inside = any(x0 <= m <= x1 for x0, x1 in tch)
            st.append(2 if any(x0 <= m <= x1 for x0, x1 in full) else int(inside))
        if st != [0, 0] and (not states or states[-1] != tuple(st)):
            states.append(tuple(st))
    first_b = next((i for i, s in enumerate(states) if s[1] > 0), len(states) - 1)
    i0 = max((i for i in range(first_b) if states[i] == (2, 0)), default=max(first_b - 1, 0))
    i1 = next((i for i in range(i0, len(states)) if states[i] == (0, 2)), len(states) - 1)
    tok = []
    for sa, sb in states[i0:i1 + 1]:
        tok.append(f"{sa}+{sb}" if sa and sb else str(sa or sb))
    return "-".join(tok)


def _schedule_follower(
    cows: list[_Cow], tag: str, weight: float, v_lead: float, target: str,
    p: SimParams, rng: np.random.Generator, tries: int = 200,
) -> _Cow | None:
    """Place a cow that steps on before the last one has left, in the ``target`` sequence.

    ``target`` is one of :data:`CROWDED_SEQUENCES` or ``"unweighable"``.  The event-order
    constraints are linear in the follower's time offset, so each try samples her gait (phase,
    speed, spacing) and picks the offset uniformly in the feasible interval.
    """
    lead = cows[-1]
    if len(lead.full) != 1 or len(lead.touching) != 1:
        return None  # only a steadily walking leader with a whole-weight time can be followed
    ((a_fs, a_fe),) = lead.full
    ((_, a_te),) = lead.touching
    z_te = max((iv[1] for o in cows[-2:-1] for iv in o.touching), default=-math.inf)
    a_alone0 = max(a_fs, z_te)
    for _ in range(tries):
        v = v_lead * rng.uniform(p.follower_speed_ratio_min, 1.0)
        g = _sample_gait(weight, v, p, rng)
        b_ts, b_te = g.touching
        b_fs, b_fe = g.full
        if b_fe - b_fs < p.min_alone_s:
            continue
        lo, hi = z_te + 1e-3 - b_ts, math.inf
        # From the moment she steps on (she is no faster, so the gap only widens afterwards) the
        # follower's front hooves stay min_gap behind the leader's hind hooves.  A hoof is always
        # within beta S / 2 of its shoulder or hip, which gives the gap between the body points.
        # A tailgater (unweighable pair) pushes her chest against the leader's rump and her front
        # hooves step between the leader's hind ones: only the body points keep tight_gap apart.
        lg = lead.gait
        if target == "unweighable":
            gap = p.tight_gap_m
        else:
            gap = p.min_gap_m + 0.5 * (lg.beta * lg.v * lg.period + g.beta * g.v * g.period)
        # leader hind at abs time t: v_l (t - t_c_l) - spacing_l; follower front: v (t - t_c)
        lo = max(lo, (gap + lg.spacing + v * b_ts) / lg.v + lead.t_c - b_ts)
        if target == "unweighable":
            hi = min(hi, a_fs - b_ts)
            # no overtaking: the leader has left before the follower stops carrying her whole weight
            lo = max(lo, a_te + p.min_alone_s - b_fe)
        else:
            two_one = target.startswith("2-2+1")
            one_two = target.endswith("1+2-2")
            if two_one:
                lo = max(lo, a_alone0 + p.min_alone_s - b_ts)
                hi = min(hi, a_fe - b_ts)
            else:
                lo = max(lo, a_fe - b_ts, a_alone0 + p.min_alone_s - b_ts)
                hi = min(hi, a_te - b_ts)
            if one_two:
                lo = max(lo, a_fe - b_fs)
                hi = min(hi, a_te - b_fs)
                lo = max(lo, a_te + p.min_alone_s - b_fe)
            else:
                lo = max(lo, a_te - b_fs)
        margin = 1e-3
        if hi - lo > 2 * margin:
            t_c = float(rng.uniform(lo + margin, hi - margin))
            return _Cow(tag, g, _plain_warp(g), t_c, "crowded")
    return None


def _reads(c: _Cow, p: SimParams, rng: np.random.Generator) -> tuple[float, ...]:
    """Tag reads: one (possibly missed or repeated) each time the tag enters the antenna field."""
    u = (p.antenna_x_m - p.head_offset_m) / c.gait.v
    out: list[float] = []
    for t in c.warp.crossings(u, True):
        latency = rng.uniform(0.0, p.read_latency_max_s)
        missed = rng.uniform() < p.p_missed_read
        n_rep = 0
        if rng.uniform() < p.p_repeated_read:
            n_rep = 1 + int(rng.uniform() < 0.3)
        delays = rng.uniform(p.repeat_delay_min_s, p.repeat_delay_max_s, size=n_rep)
        if not missed:
            t0 = c.t_c + t + latency
            out += [t0, *(t0 + np.cumsum(delays)).tolist()]
    return tuple(sorted(out))


# --------------------------------------------------------------------------- public API


def make_herd(seed: int, n: int) -> list[tuple[str, float]]:
    """Draw a herd of Holstein-like cows: unique ISO 11784 tags and true weights.

    Parameters
    ----------
    seed : int
        Seed of ``np.random.default_rng``.
    n : int
        Number of cows, >= 0.

    Returns
    -------
    list of (str, float)
        ``(tag, weight_kg)``: 15-digit tags ``"982000"`` + 9 digits (982: manufacturer code),
        weights normal(650, 70) kg clipped to [450, 800].

    Raises
    ------
    ValueError
        If ``n < 0``.

    """
    _check(isinstance(n, int | np.integer) and n >= 0, f"n must be an int >= 0, got {n!r}")
    rng = np.random.default_rng(seed)
    ids = rng.choice(10**9, size=n, replace=False) if n else np.array([], dtype=np.int64)
    w = np.clip(rng.normal(650.0, 70.0, size=n), 450.0, 800.0)
    return [(f"982000{int(i):09d}", round(float(x), 1)) for i, x in zip(ids, w, strict=True)]


def _render(cows: list[_Cow], p: SimParams, rng: np.random.Generator, t_end: float) -> np.ndarray:
    """Force samples of the scheduled cows through platform, noise and drift, kg."""
    n = int(math.ceil(t_end * p.rate_hz)) + 1
    mech = np.zeros(n)
    rate = p.rate_hz
    strike_t: list[float] = []
    strike_a: list[float] = []
    for c in cows:
        g = c.gait
        t_lo, t_hi = c.t_c + c.warp.t[0], c.t_c + c.warp.t[-1]
        i0, i1 = max(int(math.ceil(t_lo * rate)), 0), min(int(math.floor(t_hi * rate)) + 1, n)
        tl = np.arange(i0, i1) / rate - c.t_c
        tau = c.warp(tl)
        f = g.force(tau)
        for s0, s1, u in c.warp.stops():
            r = min(p.stop_blend_s, (s1 - s0) / 2)
            a = np.clip((tl - s0) / r, 0, 1) * np.clip((s1 - tl) / r, 0, 1)
            stat = g.static_force(u) * (1 + p.sway_frac * np.sin(2 * np.pi * p.sway_hz * (tl - s0)))
            f = (1 - a) * f + a * stat
        mech[i0:i1] += f
        slopes = np.diff(c.warp.tau) / np.diff(c.warp.t)  # gait seconds per real second
        for j in range(4):
            ks = np.arange(g.k_first[j], g.k_last[j] + 1)
            tds = g.period * (ks + _PHASES[j] + g.phi0)
            amp = p.heel_strike_frac * g.shares[j] * g.weight_kg
            for u_td, u_lo in zip(tds, tds + g.beta * g.period, strict=True):
                hits = c.warp.crossings(float(u_td), True)
                hits += c.warp.crossings(float(u_lo), False)
                for h in hits:
                    seg = int(np.searchsorted(c.warp.t, h, side="right")) - 1
                    speed = abs(slopes[min(max(seg, 0), slopes.size - 1)])
                    strike_t.append(c.t_c + h)
                    strike_a.append(amp * (g.v * speed) ** 2)
    if strike_t:
        st = np.asarray(strike_t)
        sa = np.asarray(strike_a)
        m = int(math.ceil(p.heel_strike_s * rate)) + 1
        idx = np.ceil(st * rate)[:, None] + np.arange(m)[None, :]
        u = idx / rate - st[:, None]
        val = sa[:, None] * np.sin(2 * np.pi * u / p.heel_strike_s) * (u < p.heel_strike_s)
        ok = (idx >= 0) & (idx < n)
        np.add.at(mech, idx[ok].astype(np.int64), val[ok])
    w = 2 * np.pi * p.ringing_hz
    num, den, _ = signal.cont2discrete(([w * w], [1.0, 2 * p.ringing_damping * w, w * w]),
                                       1.0 / rate, method="zoh")
    out = signal.lfilter(np.ravel(num), den, mech)
    t = np.arange(n) / rate
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    out += p.zero_offset_kg + sign * p.drift_kg_per_h * t / 3600.0
    out += rng.normal(0.0, p.noise_kg, size=n) if p.noise_kg > 0 else 0.0
    return out


def _finish(cows: list[_Cow], p: SimParams, rng: np.random.Generator, t0_ns: int) -> SimSession:
    t_end = max(iv[1] for c in cows for iv in c.touching) + p.lead_out_s if cows else p.lead_out_s
    force = _render(cows, p, rng, t_end)
    truths = []
    reads: list[tuple[float, str]] = []
    for i, c in enumerate(cows):
        others = [iv for o in cows[max(i - 2, 0):i + 3] if o is not c for iv in o.touching]
        alone = tuple((float(a), float(b)) for a, b in _subtract(c.full, others))
        tch = c.touching
        kind = c.kind
        if not alone:
            kind = "unweighable"
        elif kind in ("single", "crowded"):
            kind = "crowded" if _overlaps(tch, others) else "single"
        truths.append(CowTruth(
            tag=c.tag, weight_kg=c.gait.weight_kg, t_on_s=float(tch[0][0]),
            t_off_s=float(tch[-1][1]), alone_full_s=alone, kind=kind, sequence=c.sequence,
            speed_m_s=c.gait.v, tag_read_times_s=tuple(float(x) for x in c.reads),
            stride_period_s=c.gait.period,
        ))
        reads += [(x, c.tag) for x in c.reads]
    reads.sort()
    return SimSession(
        rate_hz=p.rate_hz, t0_ns=int(t0_ns), force_kg=force,
        tag_t_s=np.array([r[0] for r in reads], dtype=np.float64),
        tag_ids=tuple(r[1] for r in reads), cows=tuple(truths),
    )


def simulate_session(
    seed: int,
    n_cows: int = 12,
    params: SimParams = SimParams(),
    herd: list[tuple[str, float]] | None = None,
    t0_ns: int = 1_700_000_000 * 10**9,
) -> SimSession:
    """Simulate cows leaving the parlour over the scale.

    Parameters
    ----------
    seed : int
        Seed of ``np.random.default_rng``; the same seed gives identical output.
    n_cows : int
        Number of crossings, >= 1.  Cows are released in groups of ``params.group_size`` every
        ``params.group_interval_s`` (12 cows: one milking group).
    params : SimParams
        Simulator parameters.
    herd : list of (str, float), optional
        ``(tag, weight_kg)`` of the herd.  Crossings go through the herd in a fresh random order
        per pass, so with ``n_cows > len(herd)`` each cow crosses repeatedly.  Default:
        ``make_herd(seed, n_cows)``.
    t0_ns : int
        Epoch time of sample 0, ns.

    Returns
    -------
    SimSession
        Force samples, RFID reads and the truth of every crossing.

    Raises
    ------
    ValueError
        If ``n_cows < 1`` or ``herd`` is empty or holds a non-positive weight.

    """
    _check(isinstance(n_cows, int | np.integer) and n_cows >= 1,
           f"n_cows must be an int >= 1, got {n_cows!r}")
    herd = make_herd(seed, n_cows) if herd is None else list(herd)
    _check(len(herd) > 0, "herd must not be empty")
    _check(all(w > 0 for _, w in herd), "herd weights must be > 0 kg")
    p = params
    rng = np.random.default_rng(seed)
    order: list[int] = []
    while len(order) < n_cows:
        order += rng.permutation(len(herd)).tolist()
    cows: list[_Cow] = []
    for i in range(n_cows):
        tag, weight = herd[order[i]]
        release = p.lead_in_s + (i // p.group_size) * p.group_interval_s
        new_group = i % p.group_size == 0
        r = rng.uniform()
        c: _Cow | None = None
        prev_plain = bool(cows) and cows[-1].kind in ("single", "crowded")
        if not new_group and prev_plain and r < p.p_unweighable + p.p_crowded:
            target = ("unweighable" if r < p.p_unweighable
                      else CROWDED_SEQUENCES[int(rng.integers(len(CROWDED_SEQUENCES)))])
            c = _schedule_follower(cows, tag, weight, cows[-1].gait.v, target, p, rng)
            if c is not None:
                c.sequence = _stage_sequence(cows[-1], c)
        if c is None:
            v = float(rng.uniform(p.speed_min_m_s, p.speed_max_m_s))
            g = _sample_gait(weight, v, p, rng)
            r2 = rng.uniform()
            if r2 < p.p_stop and g.standable[1] > g.standable[0]:
                warp, kind = _stop_warp(g, rng.uniform(p.stop_min_s, p.stop_max_s), rng), "stop"
            elif r2 < p.p_stop + p.p_backoff:
                warp, kind = _backoff_warp(g, p, rng), "backoff"
            else:
                warp, kind = _plain_warp(g), "single"
            start = release
            if cows:
                start = max(start, cows[-1].touching[-1][1] + rng.uniform(p.gap_min_s, p.gap_max_s))
            t_first = warp.preimage(*g.touching)[0][0]
            c = _Cow(tag, g, warp, start - t_first, kind)
        cows.append(c)
        c.reads = _reads(c, p, rng)
    return _finish(cows, p, rng, t0_ns)


def simulate_crossing(
    seed: int,
    weight_kg: float,
    speed_m_s: float,
    params: SimParams = SimParams(),
    *,
    kind: str = "single",
    tag: str = "982000000000001",
    stop_s: float = 4.0,
    t0_ns: int = 1_700_000_000 * 10**9,
) -> SimSession:
    """Simulate one cow crossing the empty platform alone, for unit tests of estimators.

    Parameters
    ----------
    seed : int
        Seed of ``np.random.default_rng``.
    weight_kg : float
        True body weight, kg, > 0.
    speed_m_s : float
        Walking speed, m/s, > 0.
    params : SimParams
        Simulator parameters (``lead_in_s`` / ``lead_out_s`` of empty platform either side).
    kind : {"single", "stop", "backoff"}
        Walk straight over, stand still for ``stop_s`` on the platform, or step on with the front
        legs and back off before crossing.
    tag : str
        Her ISO 11784 tag.
    stop_s : float
        Standing time for ``kind="stop"``, s.
    t0_ns : int
        Epoch time of sample 0, ns.

    Returns
    -------
    SimSession
        One cow in ``cows``.

    Raises
    ------
    ValueError
        On a non-positive weight or speed, or an unknown ``kind``.

    """
    _check(weight_kg > 0, f"weight_kg must be > 0, got {weight_kg}")
    _check(speed_m_s > 0, f"speed_m_s must be > 0, got {speed_m_s}")
    _check(kind in ("single", "stop", "backoff"),
           f"kind must be 'single', 'stop' or 'backoff', got {kind!r}")
    _check(stop_s > 0, f"stop_s must be > 0, got {stop_s}")
    p = params
    rng = np.random.default_rng(seed)
    g = _sample_gait(float(weight_kg), float(speed_m_s), p, rng)
    if kind == "stop":
        _check(g.standable[1] > g.standable[0],
               "this cow never has four hooves on the platform at once; she cannot stop on it")
        warp = _stop_warp(g, stop_s, rng)
    elif kind == "backoff":
        warp = _backoff_warp(g, p, rng)
    else:
        warp = _plain_warp(g)
    t_first = warp.preimage(*g.touching)[0][0]
    c = _Cow(tag, g, warp, p.lead_in_s - t_first, kind)
    c.reads = _reads(c, p, rng)
    return _finish([c], p, rng, t0_ns)
