"""Excitations: admissible, seeded, jittable and vmappable."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jbc import constraints, signals
from jbc.sims.excitation import piecewise_constant
from tests.helpers import assert_allclose


def test_piecewise_constant_is_admissible_and_holds():
    u = np.asarray(piecewise_constant(jax.random.key(3), 2000, hold_blocks=(4, 96)))
    assert u.shape == (2000, 9)
    constraints.check_controls(u)  # ranges and sp_tank_i <= sp_hp - 5
    for j in range(9):
        changes = np.flatnonzero(np.diff(u[:, j]) != 0)
        holds = np.diff(changes)
        # a tank setpoint also moves when sp_hp moves (it is a position below sp_hp - 5)
        if signals.CONTROLS[j].startswith("sp_tank"):
            continue
        assert holds.min() >= 4 and holds.max() <= 96
        assert 2000 / 96 <= len(changes) + 1 <= 2000 / 4 + 1
    # levels cover the ranges, tanks included (not pinned to sp_hp - 5 when sp_hp is low)
    lo = np.array([signals.CHANNELS[c].low for c in signals.CONTROLS])
    hi = np.array([signals.CHANNELS[c].high for c in signals.CONTROLS])
    span = (u.max(0) - u.min(0)) / (hi - lo)
    assert span.min() > 0.6
    tank_gap = u[:, 8:9] - 5.0 - u[:, 4:8]
    assert np.mean(tank_gap > 0.5) > 0.5


def test_seeds_jit_and_vmap():
    f = jax.jit(piecewise_constant, static_argnums=1)
    a = f(jax.random.key(0), 300)
    # jit may fuse the tank arithmetic differently: equal to rounding
    assert_allclose(a, piecewise_constant(jax.random.key(0), 300), rtol=0, atol=1e-12)
    assert not np.array_equal(a, f(jax.random.key(1), 300))
    keys = jax.random.split(jax.random.key(0), 3)
    batch = jax.vmap(lambda k: piecewise_constant(k, 300))(keys)
    for i in range(3):
        assert_allclose(batch[i], piecewise_constant(keys[i], 300), rtol=0, atol=1e-12)


def test_bad_hold_blocks():
    with pytest.raises(ValueError, match="hold_blocks"):
        piecewise_constant(jax.random.key(0), 10, hold_blocks=(5, 2))


# -- multisine ------------------------------------------------------------------------------------------------

from jbc.sims import excitation as ex  # noqa: E402  (module import: `test_profile` is no test)

ZONES_AND_HP = [0, 1, 2, 3, 8]  # channels whose setpoint is the multisine itself (tanks are scaled by sp_hp)


def _spectrum(u):
    x = np.asarray(u) - np.asarray(u).mean(axis=0)
    return np.fft.rfft(x, axis=0)


def test_multisine_is_admissible_and_in_its_band(key):
    n = 960
    u = np.asarray(ex.multisine(key, n))
    assert u.shape == (n, 9)
    constraints.check_controls(u)
    lines = ex.multisine_lines(n)
    # default band: periods from 2 days (192 blocks) to 2 hours (8 blocks) on the grid 1/n
    assert lines[0] == 5 and lines[-1] == 120
    X = _spectrum(u)
    power = np.abs(X) ** 2
    in_band = np.zeros(X.shape[0], bool)
    in_band[lines] = True
    for j in ZONES_AND_HP:
        # all the power on the excited lines, with a flat amplitude spectrum there
        assert power[~in_band, j].sum() < 1e-20 * power[in_band, j].sum()
        assert_allclose(np.abs(X[lines, j]), np.abs(X[lines, j]).mean(), rtol=1e-9)
    for j in range(4, 8):
        # a tank's setpoint is its multisine scaled by the room under sp_hp - 5: the heat pump's lines
        # mix in (sum and difference frequencies), most of the power stays in the band
        assert power[in_band, j].sum() > 0.8 * power[:, j].sum()
    # span: center 0.5 +- 0.45 of each range; the peak reaches one end
    lo, hi = ex.control_bounds()
    pos = (u - np.asarray(lo)) / np.asarray(hi - lo)
    for j in ZONES_AND_HP:
        assert pos[:, j].min() >= 0.05 - 1e-12 and pos[:, j].max() <= 0.95 + 1e-12
        assert max(0.5 - pos[:, j].min(), pos[:, j].max() - 0.5) == pytest.approx(0.45)


def test_multisine_seeds_phases_jit_and_vmap(key):
    n = 960
    a = ex.multisine(key, n)
    np.testing.assert_array_equal(a, ex.multisine(jax.random.key(0), n))  # same key, same signal
    b = ex.multisine(jax.random.key(1), n)
    assert not np.allclose(a, b)
    lines = ex.multisine_lines(n)
    pa, pb = np.angle(_spectrum(a)[lines]), np.angle(_spectrum(b)[lines])
    # random phases: independent between seeds and channels, roughly uniform on the circle
    assert np.mean(np.abs(np.angle(np.exp(1j * (pa - pb)))) > 0.1) > 0.9
    assert abs(np.mean(np.exp(1j * pa[:, ZONES_AND_HP]))) < 0.2
    assert not np.allclose(pa[:, 0], pa[:, 1])
    # jit == no-jit and vmap == loop in one compilation: the jitted, vmapped batch against single calls
    keys = jax.random.split(key, 2)
    batch = jax.jit(jax.vmap(lambda k: ex.multisine(k, n, random_odd=True)))(keys)
    for i in range(2):
        assert_allclose(batch[i], ex.multisine(keys[i], n, random_odd=True), rtol=0, atol=1e-12)


def test_multisine_random_odd_and_line_options(key):
    n = 960
    u = np.asarray(ex.multisine(key, n, random_odd=True))
    constraints.check_controls(u)
    odd = ex.multisine_lines(n, random_odd=True)
    assert np.all(odd % 2 == 1)
    mag = np.abs(_spectrum(u))
    for j in ZONES_AND_HP:
        excited = mag[:, j] > 1e-6 * mag[:, j].max()
        assert not excited[0::2].any()  # even lines are detection lines
        groups = excited[odd[: odd.size // 4 * 4]].reshape(-1, 4)
        assert np.all(groups.sum(axis=1) == 3)  # one odd line per group of 4 left out at random
    drops = [np.argmin(mag[odd[:4 * (odd.size // 4)], j].reshape(-1, 4), axis=1) for j in ZONES_AND_HP]
    assert not all(np.array_equal(drops[0], d) for d in drops[1:])  # drawn per channel
    # quasi-logarithmic lines; a repeated period; crest-factor reduction keeps the spectrum flat
    log_lines = ex.multisine_lines(n, n_lines=12)
    assert log_lines.size == 12 and np.all(np.diff(log_lines) > 0)
    assert log_lines[0] == 5 and log_lines[-1] == 120 and np.diff(log_lines)[0] < np.diff(log_lines)[-1]
    p = np.asarray(ex.multisine(key, n, period_blocks=240))
    assert_allclose(p[:240], p[240:480], atol=1e-12)
    plain = np.asarray(ex.multisine(key, n))
    flat = np.asarray(ex.multisine(key, n, crest_iterations=30))
    constraints.check_controls(flat)
    X = _spectrum(flat)[ex.multisine_lines(n), 0]
    assert_allclose(np.abs(X), np.abs(X).mean(), rtol=1e-9)
    crest = lambda x: np.abs(x - x.mean()).max() / x.std()  # noqa: E731
    assert crest(flat[:, 0]) < crest(plain[:, 0]) - 0.5


def test_multisine_bad_arguments(key):
    with pytest.raises(ValueError, match="band"):
        ex.multisine(key, 100, band=(0.3, 0.6))
    with pytest.raises(ValueError, match="band"):
        ex.multisine(key, 20, band=(0.001, 0.01))  # no harmonic of 20 blocks in there
    with pytest.raises(ValueError, match="n_lines"):
        ex.multisine(key, 100, n_lines=1000)
    with pytest.raises(ValueError, match="center"):
        ex.multisine(key, 100, amplitude=0.9, center=0.8)
    with pytest.raises(ValueError, match="amplitude"):
        ex.multisine(key, 100, amplitude=[0.5] * 3)
    with pytest.raises(ValueError, match="n_blocks"):
        ex.multisine(key, 1.5)


# -- test profile -----------------------------------------------------------------------------------------------


def test_profile_shapes_periods_and_admissibility(key):
    n = 2000
    seg = ex.profile_segments(key, n)
    u = np.asarray(ex.test_profile(key, n))
    assert u.shape == (n, 9)
    constraints.check_controls(u)
    lo, hi = (np.asarray(b) for b in ex.control_bounds())
    kind, start, length, period = (np.asarray(getattr(seg, a)) for a in ("kind", "start", "length", "period_blocks"))
    phase, amp, center = (np.asarray(getattr(seg, a)) for a in ("phase", "amplitude", "center"))
    shown = start < n
    kinds_seen = set()
    for j in ZONES_AND_HP:
        kinds_seen |= set(kind[shown[:, j], j].tolist())
        assert period[shown[:, j], j].max() / period[shown[:, j], j].min() > 4  # the frequency varies
    assert kinds_seen == {ex.SINE, ex.SQUARE, ex.TRIANGLE}
    # an independent rendering of the drawn segments (numpy oracle) for the non-tank channels
    for j in ZONES_AND_HP:
        for s in np.flatnonzero(shown[:, j]):
            t = np.arange(start[s, j], min(n, start[s, j] + length[s, j]))
            theta = ((t - start[s, j]) / period[s, j] + phase[s, j]) % 1.0
            w = {ex.SINE: np.sin(2 * np.pi * theta), ex.SQUARE: np.where(theta < 0.5, 1.0, -1.0),
                 ex.TRIANGLE: 1 - 4 * np.abs(theta - 0.5)}[int(kind[s, j])]
            want = lo[j] + (hi[j] - lo[j]) * (center[s, j] + 0.5 * amp[s, j] * w)
            assert_allclose(u[t, j], want, rtol=0, atol=1e-9)
            if kind[s, j] == ex.SQUARE:
                assert len(np.unique(np.round(u[t, j], 9))) <= 2
    # segments last whole periods within 2 hours to 2 days and 1 to 4 cycles
    assert period.min() >= 8 and period.max() <= 192
    np.testing.assert_array_equal(length, np.maximum(1, np.rint(np.rint(length / period) * period)))


def test_profile_seeds_jit_and_vmap(key):
    n = 2000
    a = ex.test_profile(key, n)
    np.testing.assert_array_equal(a, ex.test_profile(jax.random.key(0), n))
    assert not np.allclose(a, ex.test_profile(jax.random.key(1), n))
    keys = jax.random.split(key, 2)
    batch = jax.jit(jax.vmap(lambda k: ex.test_profile(k, n)))(keys)  # jit and vmap, one compilation
    for i in range(2):
        assert_allclose(batch[i], ex.test_profile(keys[i], n), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="cycles"):
        ex.test_profile(key, n, cycles=(3, 1))
    with pytest.raises(ValueError, match="period_blocks"):
        ex.test_profile(key, n, period_blocks=(1.0, 4.0))
