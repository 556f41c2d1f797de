import numpy as np
import pytest

from services.estimate.core import estimate
from services.estimate.pendulum import (
    GRID_OMEGA_RAD_S,
    PendulumParams,
    fit_pendulum,
    response_grid,
    simulate,
)


def test_mean_force_is_total_weight():
    r = simulate(PendulumParams(total_mass_kg=700.0, omega_rad_s=1.0), n_steps=6)
    assert np.mean(r.force_kg) == pytest.approx(700.0, rel=0.005)


def test_force_oscillates_at_twice_the_bar_frequency():
    w = 1.0
    r = simulate(PendulumParams(omega_rad_s=w), n_steps=8)
    f = r.force_kg[r.t_s >= np.pi / w]
    spec = np.abs(np.fft.rfft(f - f.mean()))
    freqs = np.fft.rfftfreq(f.size, r.t_s[1] - r.t_s[0])
    # bars at w / (2 pi) Hz, force at twice that: one force period per step of pi / w seconds
    assert freqs[np.argmax(spec)] == pytest.approx(w / np.pi, rel=0.05)


def test_leg_switch_exchanges_angles():
    w = 1.0
    r = simulate(PendulumParams(omega_rad_s=w), n_steps=2, rate_hz=100.0)
    n = int(round(np.pi / w * 100))
    # eqs. (39)-(40): the new stance angle is the old swing angle at the end of the step
    assert r.theta_rad[n] == pytest.approx(r.phi_rad[n - 1], abs=0.01)
    assert r.phi_rad[n] == pytest.approx(r.theta_rad[n - 1], abs=0.01)
    assert r.theta_rad[0] == pytest.approx(-np.deg2rad(10.0))


@pytest.mark.parametrize(
    ("omega", "lo", "hi"),
    # What the faithful model gives for 700 kg (after the first step), against the thesis's
    # 10 / 40 / 130 kg of Figs. 6.9-6.11: the PD loop cannot hold the inverted pendulum against
    # gravity at 0.5 rad/s (the stance bar falls to ~20 deg, a large force dip), and at 1 and
    # 1.5 rad/s the bars' inertial terms are only a few kg. See the module docstring.
    [(0.5, 35.0, 50.0), (1.0, 1.0, 5.0), (1.5, 2.0, 7.0)],
)
def test_amplitudes_of_the_faithful_model(omega, lo, hi):
    r = simulate(PendulumParams(total_mass_kg=700.0, omega_rad_s=omega), n_steps=6)
    assert lo < r.amplitude_kg(1, omega) < hi


def test_body_acceleration_term_adds_oscillation():
    a = simulate(PendulumParams(omega_rad_s=1.0), n_steps=4).amplitude_kg(1, 1.0)
    b = simulate(PendulumParams(omega_rad_s=1.0, body_acceleration=True), n_steps=4)
    assert b.amplitude_kg(1, 1.0) > 2 * a


def test_inverse_fit_recovers_mass_and_frequency_of_a_model_crossing():
    w = float(GRID_OMEGA_RAD_S[20])
    r = simulate(PendulumParams(total_mass_kg=650.0, omega_rad_s=w), n_steps=8)
    seg = r.t_s >= 2 * np.pi / w
    t, x = r.t_s[seg][:200], r.force_kg[seg][:200]
    fit = fit_pendulum(t - t[0], x)
    assert fit.weight_kg == pytest.approx(650.0, rel=0.002)
    assert fit.omega_rad_s == pytest.approx(w, rel=0.05)
    est = estimate(x, 100.0, "pendulum")
    assert est.weight_kg == pytest.approx(650.0, rel=0.002)


def test_response_grid_is_cached():
    assert response_grid() is response_grid()
    g = response_grid()
    assert g.shapes.shape == (GRID_OMEGA_RAD_S.size, 64)


def test_params_validated():
    with pytest.raises(ValueError, match="omega_rad_s"):
        PendulumParams(omega_rad_s=0.0)
    with pytest.raises(ValueError, match="bar_fraction"):
        PendulumParams(bar_fraction=1.5)
    assert PendulumParams(total_mass_kg=700.0).bar_mass_kg == pytest.approx(56.0)


def test_fitted_mass_stays_within_the_samples_on_short_crossings():
    """Short crowded stretches at 50 Hz once gave 1.2-1.5 t for a 650 kg cow (free amplitude)."""
    from services.acquire.simulator import SimParams, simulate_session
    from services.estimate.weigh import weigh
    from services.evaluation import _segment, make_herd, protocol_references
    from shared.config import Settings

    seed = 1  # a development seed; (group, repeat) below held such crossings
    herd = make_herd(seed, 54)
    refs = protocol_references(seed, herd)
    weighed = 0
    for g, rep in ((2, 1), (4, 0)):
        sess = simulate_session(seed * 1000 + g * 10 + rep, n_cows=6, params=SimParams(rate_hz=50.0),
                                herd=herd[g * 6:(g + 1) * 6])
        for c in _segment(sess, refs, Settings()):
            x = np.asarray(c.samples_kg)
            est = weigh(x, c.rate_hz, c.status, "pendulum")
            if est.weight_kg is not None:
                weighed += 1
                assert x.min() <= est.weight_kg <= x.max(), (c.tag, est.weight_kg, x.min(), x.max())
    assert weighed >= 6
