"""Solar geometry, irradiance decomposition and plane-of-array irradiance in JAX.

Time enters as ``(days, seconds)``: whole days since 1970-01-01 UTC and
seconds into that UTC day (`jbc.calendar.split_days`). Both parts are exact
in float32, and every angle that grows with time is reduced modulo 360 deg
before it is rounded, so the geometry keeps ~1e-4 deg accuracy in float32
as well as in float64. All functions follow their inputs' dtype, broadcast
elementwise over ``[T]`` series, are jittable, vmappable (over locations,
surfaces, scenarios) and differentiable, with no NaN in gradients at night.

References:
  J. Meeus, *Astronomical Algorithms*, 2nd ed., Willmann-Bell, 1998
    (ch. 12 sidereal time, ch. 22 nutation, ch. 25 solar coordinates,
    ch. 40 parallax).
  I. Reda, A. Andreas, "Solar position algorithm for solar radiation
    applications", NREL/TP-560-34302, 2008 (refraction, eq. 42; test point).
  G. G. Bennett, "The calculation of astronomical refraction in marine
    navigation", J. Navigation 35, 1982.
  J. W. Spencer, "Fourier series representation of the position of the sun",
    Search 2(5), 1971.
  D. G. Erbs, S. A. Klein, J. A. Duffie, "Estimation of the diffuse radiation
    fraction for hourly, daily and monthly-average global radiation", Solar
    Energy 28(4), 1982.
  J. E. Hay, J. A. Davies, "Calculation of the solar radiation incident on an
    inclined surface", Proc. First Canadian Solar Radiation Data Workshop, 1980.
  R. Perez, P. Ineichen, R. Seals, J. Michalsky, R. Stewart, "Modeling
    daylight availability and irradiance components from direct and global
    irradiance", Solar Energy 44(5), 1990.
  F. Kasten, A. T. Young, "Revised optical air mass tables and approximation
    formula", Applied Optics 28(22), 1989.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc.pytree import Struct

__all__ = [
    "SolarPosition",
    "solar_position",
    "solar_position_at",
    "weather_solar_position",
    "extraterrestrial_normal",
    "day_of_year",
    "erbs",
    "cos_angle_of_incidence",
    "angle_of_incidence",
    "relative_airmass",
    "Isotropic",
    "HayDavies",
    "Perez",
    "PoaIrradiance",
    "poa_irradiance",
    "SOLAR_CONSTANT",
]

#: Solar constant of the Spencer extraterrestrial model, W/m2 (pvlib's default too).
SOLAR_CONSTANT = 1366.1

# Periodic planetary and lunar perturbations of the Earth's heliocentric
# longitude: the terms of VSOP87 series L0 (Bretagnon and Francou 1988, as
# tabulated in Meeus 1998 App. III and Reda and Andreas 2008 Table A4.2) with
# amplitude >= 250e-8 rad, leaving out the Keplerian terms (M, 2M, 3M) that
# the equation of the centre already holds. A cos(B + C tau), A in 1e-8 rad,
# tau in Julian millennia (TT) from J2000.0. They cut the error of the
# low-accuracy longitude from 0.01 deg to below 0.001 deg.
_VSOP87_L0_PERTURBATIONS = np.array([
    (3497, 2.7441, 5753.3849), (3418, 2.8289, 3.5231), (3136, 3.6277, 77713.7715),
    (2676, 4.4181, 7860.4194), (2343, 6.1352, 3930.2097), (1324, 0.7425, 11506.7698),
    (1273, 2.0371, 529.691), (1199, 1.1096, 1577.3435), (990, 5.233, 5884.927),
    (902, 2.045, 26.298), (857, 3.508, 398.149), (780, 1.179, 5223.694),
    (753, 2.533, 5507.553), (492, 4.205, 775.523), (357, 2.92, 0.067),
    (317, 5.849, 11790.629), (284, 1.899, 796.298), (271, 0.315, 10977.079),
])

# The same terms as (amplitude in deg, phase + 1/4 in turns, rate in turns/day).
_VSOP87_TURNS = np.stack([
    _VSOP87_L0_PERTURBATIONS[:, 0] * 1e-8 * 180.0 / np.pi,
    _VSOP87_L0_PERTURBATIONS[:, 1] / (2.0 * np.pi) + 0.25,
    _VSOP87_L0_PERTURBATIONS[:, 2] / 365250.0 / (2.0 * np.pi),
])

_DAYS_1970_TO_J2000 = 10957.0  # 2000-01-01 is day 10957; J2000.0 is its noon
_ARCSEC = 1.0 / 3600.0


def _dtype(*xs):
    """Floating dtype of the inputs (weak Python scalars do not promote).

    Integer inputs give JAX's default float (float64 under x64).
    """
    dtype = jnp.result_type(*xs)
    return dtype if jnp.issubdtype(dtype, jnp.inexact) else jnp.result_type(float)


# ---------------------------------------------------------------------------
# Solar position
# ---------------------------------------------------------------------------
class SolarPosition(Struct):
    """Topocentric position of the sun, each ``[T]`` (or broadcast), degrees.

    Attributes:
      zenith_deg: true zenith angle (no refraction), [0, 180].
      apparent_zenith_deg: zenith angle corrected for atmospheric refraction.
      azimuth_deg: azimuth, clockwise from north, [0, 360).
      elevation_deg: true elevation, ``90 - zenith_deg``.
    """

    zenith_deg: jax.Array
    apparent_zenith_deg: jax.Array
    azimuth_deg: jax.Array
    elevation_deg: jax.Array


def _mean_angle_deg(c0, rate_deg_per_day, d, f):
    """``(c0 + rate * (d + f)) mod 360`` without losing precision in float32.

    ``d`` holds whole days (exact), ``f`` a fraction of a day. The rate is
    split on the host into an integer ``k`` and a small remainder, so the large
    product ``k * d`` is reduced modulo 360 exactly before any rounding.
    """
    k = round(rate_deg_per_day)
    r = rate_deg_per_day - k
    kd = jnp.mod(jnp.mod(d, 360.0) * (k % 360), 360.0)
    return jnp.mod(c0 + kd + r * d + rate_deg_per_day * f, 360.0)


def _mean_turns(c0_turns, rate_turns_per_day, d, f):
    """``c0 + rate * (d + f)`` in turns, reduced to [-0.5, 0.5] (for small float32 terms)."""
    x = c0_turns + rate_turns_per_day * d + rate_turns_per_day * f
    return x - jnp.round(x)


def _sin_turns(x):
    """``sin(2 pi x)`` by its Taylor series to degree 11 after folding to [-1/4, 1/4].

    Absolute error below 6e-8 for any ``x``: for the small float32 correction
    terms only, where XLA's full-precision ``sin`` costs 10x more.
    """
    x = x - jnp.round(x)  # [-1/2, 1/2]
    x = jnp.where(x > 0.25, 0.5 - x, jnp.where(x < -0.25, -0.5 - x, x))  # sin(pi - a) = sin(a)
    z = (2.0 * np.pi) * x
    z2 = z * z
    return z * (1.0 + z2 * (-1.0 / 6 + z2 * (1.0 / 120 + z2 * (-1.0 / 5040 + z2 * (
        1.0 / 362880 + z2 * (-1.0 / 39916800))))))


def _standard_pressure_hpa(elevation_m):
    """ICAO standard-atmosphere pressure at ``elevation_m``, hPa."""
    return 1013.25 * (1.0 - 2.25577e-5 * elevation_m) ** 5.25588


@jax.jit
def solar_position(location, days, seconds, *, delta_t_s: float = 67.0,
                   temperature_c=12.0, pressure_hpa=None) -> SolarPosition:
    """Sun position seen from ``location`` at UTC ``(days, seconds)``.

    Solar coordinates from Meeus (1998) ch. 25 (geometric longitude with the
    equation of the centre to 3M, eccentricity, radius vector) plus the 18
    largest periodic perturbation terms of VSOP87 (see
    ``_VSOP87_L0_PERTURBATIONS``), with the main
    nutation terms of ch. 22 (four in longitude and obliquity), aberration
    ``-20.4898"/R``, apparent sidereal time (eq. 12.4 plus the equation of the
    equinoxes) and the solar parallax ``8.794"/R`` in zenith (ch. 40).
    Refraction for the apparent zenith is the SPA's Bennett-type formula
    (Reda and Andreas 2008, eq. 42), applied while the sun is above
    ``-0.8333`` deg. Agrees with NREL SPA to about 0.002 deg in zenith over
    1950-2050 (tested against pvlib's ``nrel_numpy``); azimuth errors grow as
    ``1 / sin(zenith)`` near the zenith, as for any algorithm.

    Precision and cost: the mean longitude, sidereal time and the horizontal
    coordinates run in the inputs' dtype; the small corrections (equation of
    the centre, perturbations, nutation, aberration, parallax, refraction; all
    below 2 deg) and the obliquity's sine and cosine run in float32, through a
    short polynomial sine where XLA's ``sin`` would cost ten times more. That
    keeps them to ~1e-6 deg, far below the algorithm's own error, and makes
    float64 inputs cost little more than float32 ones. Float32 inputs give
    float32 outputs of the same accuracy (``days``/``seconds`` are exact).

    Args:
      location: a `jbc.sims.weather.Location` (its numeric leaves may be
        batched under ``vmap``).
      days: whole days since 1970-01-01 UTC, ``[T]`` (float; exact integers).
      seconds: seconds into the UTC day, ``[T]``, in ``[0, 86400)``.
      delta_t_s: TT - UT in seconds (shifts the solar longitude only; 67 s is
        pvlib's default).
      temperature_c: air temperature for refraction, degC.
      pressure_hpa: air pressure for refraction, hPa; ``None`` takes the
        standard atmosphere at ``location.elevation_m``.

    Returns:
      `SolarPosition` of arrays broadcast from ``days`` and ``seconds``, in
      their floating dtype.
    """
    dtype = _dtype(days, seconds)
    lo = jnp.float32  # small corrections (< 2 deg): float32 keeps them to ~1e-7 deg
    d = jnp.asarray(days, dtype) - _DAYS_1970_TO_J2000
    f_ut = jnp.asarray(seconds, dtype) / calendar.SECONDS_PER_DAY - 0.5
    f_tt = f_ut + delta_t_s / calendar.SECONDS_PER_DAY
    d_lo, f_lo = d.astype(lo), f_tt.astype(lo)
    n_lo = d_lo + f_lo
    T = n_lo / 36525.0  # Julian centuries (TT) from J2000.0

    # Meeus (25.2)-(25.4): mean longitude (full precision), mean anomaly,
    # eccentricity, equation of the centre (sin 2M, sin 3M from sin M, cos M).
    L0 = _mean_angle_deg(280.46646, 36000.76983 / 36525.0, d, f_tt) + 0.0003032 * T.astype(dtype) ** 2
    M = _mean_turns(357.52911 / 360.0, 35999.05029 / 36525.0 / 360.0, d_lo, f_lo) - 0.0001537 / 360.0 * T**2
    sin_M, cos_M = _sin_turns(M), _sin_turns(M + 0.25)
    sin_2M = 2.0 * sin_M * cos_M
    sin_3M = sin_M * (3.0 - 4.0 * sin_M**2)
    e = 0.016708634 - 0.000042037 * T - 0.0000001267 * T**2
    C = ((1.914602 - 0.004817 * T - 0.000014 * T**2) * sin_M
         + (0.019993 - 0.000101 * T) * sin_2M + 0.000289 * sin_3M)  # deg
    Cr = jnp.deg2rad(C)  # |C| < 0.034 rad: cos(M + C) by its short series
    cos_nu = cos_M * (1.0 - Cr**2 / 2.0 + Cr**4 / 24.0) - sin_M * (Cr - Cr**3 / 6.0 + Cr**5 / 120.0)
    R = 1.000001018 * (1.0 - e**2) / (1.0 + e * cos_nu)  # AU

    # VSOP87 periodic perturbations of the longitude, deg.
    A, B, Cf = (jnp.asarray(c, lo) for c in _VSOP87_TURNS)
    phase = B + Cf * d_lo[..., None] + Cf * f_lo[..., None]  # turns, + 1/4: cos as sin
    pert = jnp.matmul(_sin_turns(phase), A, precision=jax.lax.Precision.HIGHEST)

    # Meeus ch. 22, low-accuracy nutation (0.5" in longitude, 0.1" in obliquity).
    omega = _mean_turns(125.04452 / 360.0, -1934.136261 / 36525.0 / 360.0, d_lo, f_lo)
    two_Ls = _mean_turns(2 * 280.4665 / 360.0, 2 * 36000.7698 / 36525.0 / 360.0, d_lo, f_lo)
    two_Lm = _mean_turns(2 * 218.3165 / 360.0, 2 * 481267.8813 / 36525.0 / 360.0, d_lo, f_lo)
    sin_om, cos_om = _sin_turns(omega), _sin_turns(omega + 0.25)
    sin_2Ls, cos_2Ls = _sin_turns(two_Ls), _sin_turns(two_Ls + 0.25)
    sin_2Lm, cos_2Lm = _sin_turns(two_Lm), _sin_turns(two_Lm + 0.25)
    dpsi = (-17.20 * sin_om - 1.32 * sin_2Ls - 0.23 * sin_2Lm + 0.21 * 2.0 * sin_om * cos_om) * _ARCSEC
    deps = (9.20 * cos_om + 0.57 * cos_2Ls + 0.10 * cos_2Lm - 0.09 * (2.0 * cos_om**2 - 1.0)) * _ARCSEC
    eps = (23.0 + 26.0 / 60.0 + 21.448 * _ARCSEC
           + (-46.8150 * T - 0.00059 * T**2 + 0.001813 * T**3) * _ARCSEC + deps) / 360.0  # turns
    sin_eps, cos_eps = _sin_turns(eps), _sin_turns(eps + 0.25)
    T_ut = T - delta_t_s / calendar.SECONDS_PER_DAY / 36525.0
    d_lam = C + pert + dpsi - 20.4898 * _ARCSEC / R  # deg
    d_theta = 0.000387933 * T_ut**2 - T_ut**3 / 38710000.0 + dpsi * cos_eps  # deg
    sin_eps, cos_eps = sin_eps.astype(dtype), cos_eps.astype(dtype)

    # Apparent longitude (nutation, aberration) and declination.
    lam = jnp.deg2rad(L0 + d_lam.astype(dtype))

    # Meeus (12.4) mean sidereal time at Greenwich (UT), + equation of equinoxes,
    # + longitude: local apparent sidereal time.
    theta = jnp.deg2rad(_mean_angle_deg(280.46061837, 360.98564736629, d, f_ut)
                        + d_theta.astype(dtype) + jnp.asarray(location.longitude_deg, dtype))
    sin_lam, cos_lam, sin_th, cos_th = jnp.sin(lam), jnp.cos(lam), jnp.sin(theta), jnp.cos(theta)
    sin_dec = sin_eps * sin_lam
    # Hour angle H = theta - alpha without alpha itself, since (beta = 0)
    # cos(dec) cos(alpha) = cos(lam) and cos(dec) sin(alpha) = cos(eps) sin(lam):
    cd_cos_H = cos_th * cos_lam + sin_th * cos_eps * sin_lam  # cos(dec) cos(H)
    cd_sin_H = sin_th * cos_lam - cos_th * cos_eps * sin_lam  # cos(dec) sin(H)

    # Local horizontal frame: unit vector to the sun (east, north, up).
    phi = jnp.deg2rad(jnp.asarray(location.latitude_deg, dtype))
    sin_phi, cos_phi = jnp.sin(phi), jnp.cos(phi)
    east = -cd_sin_H
    north = cos_phi * sin_dec - sin_phi * cd_cos_H
    up = sin_phi * sin_dec + cos_phi * cd_cos_H
    horiz2 = east**2 + north**2
    horiz = jnp.sqrt(jnp.where(horiz2 > 0, horiz2, 1.0))
    horiz = jnp.where(horiz2 > 0, horiz, 0.0)  # = cos(geocentric elevation)
    geo_elev = jnp.rad2deg(jnp.arctan2(up, horiz))
    safe_e = jnp.where(horiz2 > 0, east, 0.0)
    safe_n = jnp.where(horiz2 > 0, north, 1.0)
    azimuth = jnp.mod(jnp.rad2deg(jnp.arctan2(safe_e, safe_n)), 360.0)

    # Parallax in altitude (Meeus ch. 40, spherical Earth): h' = h - xi cos h.
    xi = 8.794 * _ARCSEC / R
    elev = geo_elev - (xi * horiz.astype(lo)).astype(dtype)

    # Refraction (SPA eq. 42), only while the sun's upper limb can be seen.
    if pressure_hpa is None:
        pressure_hpa = _standard_pressure_hpa(jnp.asarray(location.elevation_m, lo))
    up_lim = elev >= -(0.26667 + 0.5667)
    e_safe = jnp.where(up_lim, elev, 10.0).astype(lo)
    refr = ((pressure_hpa / 1010.0) * (283.0 / (273.0 + temperature_c))
            * 1.02 / (60.0 * jnp.tan(jnp.deg2rad(e_safe + 10.3 / (e_safe + 5.11)))))
    refr = jnp.where(up_lim, refr.astype(dtype), 0.0)

    zenith = 90.0 - elev
    return SolarPosition(
        zenith_deg=zenith.astype(dtype),
        apparent_zenith_deg=(zenith - refr).astype(dtype),
        azimuth_deg=azimuth.astype(dtype),
        elevation_deg=elev.astype(dtype),
    )


def _check_location(location) -> None:
    if hasattr(location, "validate"):
        location.validate()


def solar_position_at(location, t_s, **kwargs) -> SolarPosition:
    """Sun position at UTC POSIX seconds ``t_s`` ``[T]`` (host-side split).

    ``t_s`` must be concrete (a NumPy array or list, float64 where possible);
    it is split on the host by `jbc.calendar.split_days` and passed to
    `solar_position` with ``kwargs``. Outputs are float64 when x64 is on,
    else float32.

    Raises:
      ValueError: ``t_s`` is not finite or not at most 1-D.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim > 1:
        raise ValueError(f"solar_position_at: t_s: expected shape [T], got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("solar_position_at: t_s: expected finite POSIX seconds, got NaN/inf")
    _check_location(location)
    days, secs = calendar.split_days(t)
    return solar_position(location, jnp.asarray(days), jnp.asarray(secs), **kwargs)


def weather_solar_position(weather, **kwargs) -> SolarPosition:
    """Sun position at the MIDPOINT of each interval of a `Weather`, ``[T]``.

    Irradiance samples are means over ``(t_k - step_s, t_k]``, so the sun is
    taken at ``t_k - step_s / 2``. Works under ``jit`` (the time grid is
    static). Output dtype follows ``weather.ghi``.
    """
    t_mid = weather.times_s() - 0.5 * weather.step_s
    days, secs = calendar.split_days(t_mid)
    dtype = _dtype(weather.ghi)
    return solar_position(weather.location, jnp.asarray(days, dtype), jnp.asarray(secs, dtype),
                          **kwargs)


# ---------------------------------------------------------------------------
# Extraterrestrial irradiance and decomposition
# ---------------------------------------------------------------------------
@jax.jit
def day_of_year(days) -> jax.Array:
    """Day of the (proleptic Gregorian) UTC year, 1..366, of ``days`` since 1970.

    Civil-from-days on 400-year eras (March-based years), in floating point;
    exact for integer days within float32's 2**24 range.
    """
    dtype = _dtype(days)
    z = jnp.floor(jnp.asarray(days, dtype)) + 719468.0  # days since 0000-03-01
    era = jnp.floor(z / 146097.0)
    doe = z - era * 146097.0  # day of era, [0, 146096]
    yoe = jnp.floor((doe - jnp.floor(doe / 1460.0) + jnp.floor(doe / 36524.0)
                     - jnp.floor(doe / 146096.0)) / 365.0)  # year of era, [0, 399]
    doy_mar = doe - (365.0 * yoe + jnp.floor(yoe / 4.0) - jnp.floor(yoe / 100.0))  # from 1 March
    leap = (jnp.mod(yoe, 4.0) == 0) & ((jnp.mod(yoe, 100.0) != 0) | (yoe == 0))
    # Mar-Dec belong to year yoe (leap day before them if leap); Jan-Feb to the next.
    return jnp.where(doy_mar >= 306.0, doy_mar - 305.0, doy_mar + 60.0 + leap.astype(dtype))


@jax.jit
def extraterrestrial_normal(days) -> jax.Array:
    """Extraterrestrial irradiance on a sun-facing plane, W/m2, ``[T]``.

    ``1366.1 * (R0/R)^2`` with the Spencer (1971) eccentricity series on the
    day angle ``B = 2 pi (doy - 1) / 365`` of the UTC day of year, as
    ``pvlib.irradiance.get_extra_radiation``'s default (``method="spencer"``,
    ``solar_constant=1366.1``).

    Args:
      days: days since 1970-01-01 UTC ``[T]`` (fractional parts are dropped).
    """
    B = 2.0 * jnp.pi / 365.0 * (day_of_year(days) - 1.0)
    r2 = (1.00011 + 0.034221 * jnp.cos(B) + 0.00128 * jnp.sin(B)
          + 0.000719 * jnp.cos(2.0 * B) + 0.000077 * jnp.sin(2.0 * B))
    return SOLAR_CONSTANT * r2


@jax.jit
def erbs(ghi, zenith_deg, dni_extra, *, min_cos_zenith: float = 0.065,
         max_zenith_deg: float = 87.0) -> tuple[jax.Array, jax.Array]:
    """Split global horizontal irradiance into direct normal and diffuse (Erbs 1982).

    Clearness index ``kt = ghi / (dni_extra * max(cos z, min_cos_zenith))``,
    clipped to ``[0, 1]``; diffuse fraction ``1 - 0.09 kt`` (kt <= 0.22),
    ``0.9511 - 0.1604 kt + 4.388 kt^2 - 16.638 kt^3 + 12.336 kt^4``
    (0.22 < kt <= 0.8), ``0.165`` (kt > 0.8). ``dhi = df * ghi``,
    ``dni = (ghi - dhi) / cos z``. Where ``zenith_deg > max_zenith_deg`` or
    ``ghi < 0``: ``dni = 0`` and ``dhi = ghi``. Same conventions as
    ``pvlib.irradiance.erbs``.

    Args:
      ghi: global horizontal irradiance, W/m2, ``[T]``.
      zenith_deg: true solar zenith, deg, ``[T]``.
      dni_extra: extraterrestrial normal irradiance, W/m2, ``[T]``.

    Returns:
      ``(dni, dhi)``, W/m2, each ``[T]``.
    """
    z = jnp.deg2rad(zenith_deg)
    cos_z = jnp.cos(z)
    kt = jnp.clip(ghi / (dni_extra * jnp.maximum(cos_z, min_cos_zenith)), 0.0, 1.0)
    df = jnp.where(kt <= 0.22, 1.0 - 0.09 * kt,
                   jnp.where(kt <= 0.8,
                             0.9511 + kt * (-0.1604 + kt * (4.388 + kt * (-16.638 + kt * 12.336))),
                             0.165))
    dhi = df * ghi
    ok = (zenith_deg <= max_zenith_deg) & (ghi >= 0)
    dni = jnp.where(ok, (ghi - dhi) / jnp.where(ok, cos_z, 1.0), 0.0)
    return dni, jnp.where(ok, dhi, ghi)


# ---------------------------------------------------------------------------
# Plane of array
# ---------------------------------------------------------------------------
def cos_angle_of_incidence(surface_tilt_deg, surface_azimuth_deg, zenith_deg, azimuth_deg):
    """Cosine of the angle between the sun and the surface normal, in [-1, 1].

    ``cos(aoi) = cos(beta) cos(z) + sin(beta) sin(z) cos(A - gamma)`` for a
    surface of tilt ``beta`` and azimuth ``gamma`` (clockwise from north).
    """
    b = jnp.deg2rad(surface_tilt_deg)
    z = jnp.deg2rad(zenith_deg)
    c = (jnp.cos(b) * jnp.cos(z)
         + jnp.sin(b) * jnp.sin(z) * jnp.cos(jnp.deg2rad(azimuth_deg - surface_azimuth_deg)))
    return jnp.clip(c, -1.0, 1.0)


def _arccos_deg(c):
    """``arccos`` in degrees with finite gradients at ``c = +-1``."""
    inside = jnp.abs(c) < 1.0
    a = jnp.rad2deg(jnp.arccos(jnp.where(inside, c, 0.0)))
    return jnp.where(inside, a, jnp.where(c >= 1.0, 0.0, 180.0))


def angle_of_incidence(surface_tilt_deg, surface_azimuth_deg, zenith_deg, azimuth_deg):
    """Angle of incidence of the beam on the surface, deg, in [0, 180]."""
    return _arccos_deg(cos_angle_of_incidence(surface_tilt_deg, surface_azimuth_deg,
                                              zenith_deg, azimuth_deg))


def relative_airmass(apparent_zenith_deg):
    """Kasten and Young (1989) relative optical air mass; 0 where the sun is down.

    ``1 / (cos z + 0.50572 (96.07995 - z)^-1.6364)`` for ``z <= 90``.
    """
    up = apparent_zenith_deg <= 90.0
    z = jnp.where(up, apparent_zenith_deg, 0.0)
    am = 1.0 / (jnp.cos(jnp.deg2rad(z)) + 0.50572 * (96.07995 - z) ** -1.6364)
    return jnp.where(up, am, 0.0)


# Sky models are configuration without numbers: `Struct`s with no leaves. Passed
# to jitted code as ordinary arguments, their class is the whole treedef, so
# each model gets its own compiled program; they are also hashable (equal by
# class), so they work as static arguments too.
class Isotropic(Struct):
    """Isotropic sky: ``dhi (1 + cos beta) / 2`` (Liu and Jordan)."""

    needs_dni_extra = False

    def sky_diffuse(self, tilt_rad, cos_aoi, position, dni, dhi, dni_extra):
        return dhi * 0.5 * (1.0 + jnp.cos(tilt_rad))


class HayDavies(Struct):
    """Hay and Davies (1980): circumsolar share by the anisotropy index.

    ``AI = dni / dni_extra``, ``Rb = max(cos aoi, 0) / max(cos z, 0.01745)``,
    sky diffuse ``= max(dhi (1 - AI)(1 + cos beta)/2, 0) + max(dhi AI Rb, 0)``
    (pvlib's ``haydavies`` conventions).
    """

    needs_dni_extra = True

    def sky_diffuse(self, tilt_rad, cos_aoi, position, dni, dhi, dni_extra):
        AI = dni / dni_extra
        Rb = jnp.maximum(cos_aoi, 0.0) / jnp.maximum(jnp.cos(jnp.deg2rad(position.zenith_deg)), 0.01745)
        iso = jnp.maximum(dhi * (1.0 - AI) * 0.5 * (1.0 + jnp.cos(tilt_rad)), 0.0)
        return iso + jnp.maximum(dhi * AI * Rb, 0.0)


# Perez et al. (1990), Table 6, "allsitescomposite1990": rows = sky clearness
# bins, columns = (f11, f12, f13) and (f21, f22, f23).
_COS_85 = float(np.cos(np.deg2rad(85.0)))  # a Python float: weak, keeps float32 inputs float32
_PEREZ_EPS_EDGES = (1.065, 1.23, 1.5, 1.95, 2.8, 4.5, 6.2)
_PEREZ_F1 = np.array([
    [-0.008, 0.588, -0.062], [0.130, 0.683, -0.151], [0.330, 0.487, -0.221],
    [0.568, 0.187, -0.295], [0.873, -0.392, -0.362], [1.132, -1.237, -0.412],
    [1.060, -1.600, -0.359], [0.678, -0.327, -0.250]])
_PEREZ_F2 = np.array([
    [-0.060, 0.072, -0.022], [-0.019, 0.066, -0.029], [0.055, -0.064, -0.026],
    [0.109, -0.152, -0.014], [0.226, -0.462, 0.001], [0.288, -0.823, 0.056],
    [0.264, -1.127, 0.131], [0.156, -1.377, 0.251]])


class Perez(Struct):
    """Perez et al. (1990) anisotropic sky, "allsitescomposite1990" coefficients.

    Sky clearness ``eps = ((dhi + dni)/dhi + k z^3) / (1 + k z^3)``
    (``k = 1.041``, ``z`` in rad), brightness ``Delta = dhi AM / dni_extra``
    with the Kasten-Young air mass of the apparent zenith; ``F1 = max(f11 +
    f12 Delta + f13 z, 0)``, ``F2 = f21 + f22 Delta + f23 z`` from the
    clearness bin; sky diffuse ``= max(dhi ((1 - F1)(1 + cos beta)/2 + F1 a/b
    + F2 sin beta), 0)`` with ``a = max(cos aoi, 0)``, ``b = max(cos z,
    cos 85deg)``. Zero where ``dhi <= 0`` or the sun is below the horizon.
    """

    needs_dni_extra = True

    def sky_diffuse(self, tilt_rad, cos_aoi, position, dni, dhi, dni_extra):
        z = jnp.deg2rad(position.zenith_deg)
        kz3 = 1.041 * z**3
        valid = (dhi > 0) & (position.apparent_zenith_deg <= 90.0)
        dhi_safe = jnp.where(valid, dhi, 1.0)
        eps = ((dhi_safe + dni) / dhi_safe + kz3) / (1.0 + kz3)
        delta = dhi * relative_airmass(position.apparent_zenith_deg) / dni_extra
        # Coefficients of the clearness bin as a sum of steps at the bin edges
        # (elementwise selects: fuses and parallelises, unlike a gather).
        f = [float(c) for c in np.concatenate([_PEREZ_F1[0], _PEREZ_F2[0]])]
        for edge, step in zip(_PEREZ_EPS_EDGES, np.diff(np.hstack([_PEREZ_F1, _PEREZ_F2]), axis=0)):
            above = eps >= edge
            f = [fk + jnp.where(above, float(sk), 0.0) for fk, sk in zip(f, step)]
        F1 = jnp.maximum(f[0] + f[1] * delta + f[2] * z, 0.0)
        F2 = f[3] + f[4] * delta + f[5] * z
        a = jnp.maximum(cos_aoi, 0.0)
        b = jnp.maximum(jnp.cos(z), _COS_85)
        sky = dhi * (0.5 * (1.0 - F1) * (1.0 + jnp.cos(tilt_rad)) + F1 * a / b + F2 * jnp.sin(tilt_rad))
        return jnp.where(valid, jnp.maximum(sky, 0.0), 0.0)


class PoaIrradiance(Struct):
    """Irradiance on the plane of array, W/m2, each ``[T]``; ``aoi_deg`` in deg."""

    poa_global: jax.Array
    poa_direct: jax.Array
    poa_sky_diffuse: jax.Array
    poa_ground_diffuse: jax.Array
    aoi_deg: jax.Array

    @property
    def poa_diffuse(self) -> jax.Array:
        return self.poa_sky_diffuse + self.poa_ground_diffuse


def _check_poa_inputs(tilt, azimuth, position, albedo, **series) -> None:
    """Boundary checks of `poa_irradiance` on concrete inputs (skipped under tracing)."""
    for name, value, lo, hi in (("surface_tilt_deg", tilt, 0.0, 180.0),
                                ("surface_azimuth_deg", azimuth, -360.0, 360.0),
                                ("albedo", albedo, 0.0, 1.0)):
        if isinstance(value, jax.core.Tracer):
            continue
        v = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(v)) or np.any(v < lo) or np.any(v > hi):
            raise ValueError(f"poa_irradiance: {name}: expected finite values in [{lo}, {hi}], got {v}")
    shape = np.shape(position.zenith_deg)
    for name, value in series.items():
        if value is None or isinstance(value, jax.core.Tracer):
            continue
        v = np.asarray(value)
        try:
            ok = np.broadcast_shapes(v.shape, shape) == shape
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"poa_irradiance: {name}: expected shape {list(shape)} like the solar "
                             f"position (or a scalar), got {list(v.shape)}")
        if not np.all(np.isfinite(v)):
            i = int(np.argmax(~np.isfinite(v.ravel())))
            raise ValueError(f"poa_irradiance: {name}: sample {i} is {v.ravel()[i]}; expected finite W/m2")


def poa_irradiance(surface_tilt_deg, surface_azimuth_deg, position: SolarPosition, dni, ghi, dhi, *,
                   dni_extra=None, sky=Isotropic(), albedo=0.2) -> PoaIrradiance:
    """Transpose horizontal irradiance onto a tilted plane.

    ``poa_direct = max(dni cos(aoi), 0)``, sky diffuse from the ``sky`` model
    (`Isotropic`, `HayDavies`, `Perez`), ground-reflected
    ``ghi albedo (1 - cos beta) / 2``; ``poa_global`` is their sum.

    Args:
      surface_tilt_deg: tilt from horizontal, deg, in [0, 180] (90: a wall).
      surface_azimuth_deg: azimuth of the surface normal, clockwise from
        north (180 = south), deg.
      position: `SolarPosition` ``[T]``.
      dni, ghi, dhi: direct normal, global and diffuse horizontal irradiance,
        W/m2, ``[T]``.
      dni_extra: extraterrestrial normal irradiance, W/m2 ``[T]``; required by
        `HayDavies` and `Perez`.
      sky: the sky diffuse model, an object (not a string): a pytree without
        leaves, passed through ``jax.jit`` as an ordinary argument.
      albedo: ground reflectance, [0, 1].

    Returns:
      `PoaIrradiance`.

    Raises:
      ValueError: ``sky`` needs ``dni_extra`` and none was given; on concrete
        inputs, a tilt outside [0, 180], an albedo outside [0, 1], an
        irradiance series with NaN or a shape unlike the position's.
    """
    _check_poa_inputs(surface_tilt_deg, surface_azimuth_deg, position, albedo,
                      dni=dni, ghi=ghi, dhi=dhi, dni_extra=dni_extra)
    if getattr(sky, "needs_dni_extra", False) and dni_extra is None:
        raise ValueError(f"poa_irradiance: dni_extra: {type(sky).__name__} needs the extraterrestrial "
                         "normal irradiance (see extraterrestrial_normal)")
    return _poa_irradiance(surface_tilt_deg, surface_azimuth_deg, position, dni, ghi, dhi,
                           dni_extra, sky, albedo)


@jax.jit
def _poa_irradiance(surface_tilt_deg, surface_azimuth_deg, position, dni, ghi, dhi, dni_extra, sky,
                    albedo) -> PoaIrradiance:
    tilt = jnp.deg2rad(surface_tilt_deg)
    cos_aoi = cos_angle_of_incidence(surface_tilt_deg, surface_azimuth_deg,
                                     position.zenith_deg, position.azimuth_deg)
    direct = jnp.maximum(dni * cos_aoi, 0.0)
    sky_diffuse = sky.sky_diffuse(tilt, cos_aoi, position, dni, dhi, dni_extra)
    ground = ghi * albedo * 0.5 * (1.0 - jnp.cos(tilt))
    return PoaIrradiance(
        poa_global=direct + sky_diffuse + ground,
        poa_direct=direct,
        poa_sky_diffuse=sky_diffuse,
        poa_ground_diffuse=ground,
        aoi_deg=_arccos_deg(cos_aoi),
    )
