"""The random processes of the synthetic weather: draws, AR(1), Gamma and Beta laws, the daily clear-sky index.

Pure JAX, written for one draw and used inside the jitted
`jbc.sims.weather.synthetic.generate_weather`: every random number comes
from one `draw_blocks` call on its key, and the processes turn those draws
into series with `lax.scan` and vectorised transforms (no rejection loops,
so compilation stays quick).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jbc import _random

from jbc.sims.weather.climate import K_MAX, SyntheticClimate

__all__ = ["GAMMA_TRIES", "ar1", "beta_shape", "daily_clear_sky_index", "draw_blocks", "gamma_from_draws",
           "running_mean"]

#: Marsaglia-Tsang proposals drawn side by side per Gamma variate (`gamma_from_draws`).
GAMMA_TRIES = 6


def draw_blocks(key, shapes: dict[str, tuple[int, ...]], normal: tuple[str, ...], dtype) -> dict[str, jax.Array]:
    """Named blocks of independent uniform (or, for the names in ``normal``, standard normal) draws.

    All come from one `jbc._random.uniform` call (the same numbers in
    float32 and float64), sliced: one threefry
    kernel instead of one per block keeps the jitted generator quick to
    compile. The normal blocks come first in the draw, then the uniform
    ones, each group in the order of ``shapes``; normals by the inverse CDF.

    Args:
      key: a ``jax.random`` key.
      shapes: the shape of each block, by name.
      normal: names of the blocks to transform to standard normals.
      dtype: floating dtype of the draws.

    Returns:
      The blocks by name, each of its shape; uniforms lie in ``(0, 1)``.
    """
    names = [n for n in shapes if n in normal] + [n for n in shapes if n not in normal]
    sizes = [math.prod(shapes[n]) for n in names]
    flat = _random.uniform(key, (sum(sizes),), dtype)
    n_normal = sum(size for n, size in zip(names, sizes, strict=True) if n in normal)
    flat = jnp.concatenate([jax.scipy.special.ndtri(flat[:n_normal]), flat[n_normal:]])
    blocks, start = {}, 0
    for n, size in zip(names, sizes, strict=True):
        blocks[n] = flat[start:start + size].reshape(shapes[n])
        start += size
    return blocks


def ar1(phi, e):
    """Unit-variance AR(1) ``x_t = phi_t x_{t-1} + sqrt(1 - phi_t^2) e_t`` with ``x_0 = e_0``.

    Args:
      phi: lag-1 coefficients ``phi_t`` in ``(-1, 1)``, ``[T, m]`` (``phi_0`` unused).
      e: standard normal innovations ``e_t`` ``[T, m]``.

    Returns:
      ``x`` ``[T, m]``: ``m`` independent processes.
    """
    def step(x, inputs):
        phi_t, e_t = inputs
        x = phi_t * x + jnp.sqrt(1.0 - phi_t**2) * e_t
        return x, x

    _, xs = jax.lax.scan(step, e[0], (phi[1:], e[1:]))
    return jnp.concatenate([e[:1], xs])


def running_mean(x, width: int):
    """Centred running mean of ``x [T]`` over ``width`` samples, over fewer at the ends."""
    kernel = jnp.ones((width,), x.dtype)
    return jnp.convolve(x, kernel, mode="same") / jnp.convolve(jnp.ones_like(x), kernel, mode="same")


def beta_shape(mean, sd):
    """Shapes ``(a, b)`` of the Beta law on ``[0, K_MAX]`` with this mean and sd.

    The mean is clipped to ``[0.02, 0.98] K_MAX`` and the variance capped at
    0.9 times the largest one a Beta law of that mean can have.
    """
    mu = jnp.clip(mean / K_MAX, 0.02, 0.98)
    var = jnp.minimum((sd / K_MAX) ** 2, 0.9 * mu * (1.0 - mu))
    nu = mu * (1.0 - mu) / var - 1.0
    return mu * nu, (1.0 - mu) * nu


def gamma_from_draws(x, u, u_boost, alpha):
    """Gamma(alpha, 1) variates from given normals and uniforms, without a rejection loop.

    Marsaglia and Tsang (2000) for ``alpha + 1 >= 1``: with
    ``d = alpha + 1 - 1/3``, ``c = 1 / sqrt(9 d)`` and ``v = (1 + c x)^3``,
    the proposal ``d v`` is accepted when ``log u < x^2 / 2 + d - d v + d log v``.
    `GAMMA_TRIES` proposals side by side (each accepted with probability
    >= 0.95, so all fail with probability < 2e-8; then the last one is kept),
    scaled by ``u_boost^(1/alpha)`` to reach ``alpha`` (their boost, valid for
    any ``alpha > 0``). ``jax.random.gamma`` draws the same law inside a
    ``while_loop`` with its own key splits, which costs seconds of compilation.

    Args:
      x: standard normals ``[GAMMA_TRIES, *shape]``.
      u: uniforms ``[GAMMA_TRIES, *shape]``.
      u_boost: uniforms ``[*shape]``.
      alpha: shapes ``[*shape]``.

    Returns:
      The variates ``[*shape]``.
    """
    d = alpha + 1.0 - 1.0 / 3.0
    c = 1.0 / jnp.sqrt(9.0 * d)
    v_root = 1.0 + c * x
    v = jnp.maximum(v_root, 1e-12) ** 3
    accepted = (v_root > 0) & (jnp.log(u) < 0.5 * x**2 + d - d * v + d * jnp.log(v))
    first = jnp.where(accepted.any(axis=0), jnp.argmax(accepted, axis=0), x.shape[0] - 1)
    g = d * jnp.take_along_axis(v, first[None], axis=0)[0]
    return g * u_boost ** (1.0 / alpha)


def _beta_from_gammas(g_a, g_b):
    """``G_a / (G_a + G_b)``, a Beta(a, b) variate from Gamma(a) and Gamma(b) ones (0.5 if both vanish)."""
    return jnp.where(g_a + g_b > 0, g_a / jnp.maximum(g_a + g_b, 1e-30), 0.5)


def daily_clear_sky_index(climate: SyntheticClimate, draws: dict[str, jax.Array], month, seg, seg_month,
                          clear_sky_daily, n_segments: int):
    """Daily clear-sky index ``K_d``: a clear/cloudy Markov chain, Beta in each state, typical months.

    Each of ``C`` candidate series is a two-state chain (stationary share of
    clear days ``p = p_clear``, lag-1 autocorrelation ``lambda =
    clear_persistence``) with a Beta law on ``[0, K_MAX]`` inside each state;
    for every (year, month) the candidate whose irradiation-weighted mean
    index is closest to ``k_mean`` is kept.

    Args:
      climate: the model parameters.
      draws: the blocks of `draw_blocks`: ``chain [n_days, C]``,
        ``gamma_normal``, ``gamma_uniform`` ``[GAMMA_TRIES, 4, n_days, C]`` and
        ``gamma_boost [4, n_days, C]``.
      month: month 0..11 of each day ``[n_days]``.
      seg: (year, month) segment of each day ``[n_days]``.
      seg_month: month 0..11 of each segment ``[n_segments]``.
      clear_sky_daily: daily clear-sky irradiation (weights), ``[n_days]``.
      n_segments: number of (year, month) segments (static).

    Returns:
      ``K_d`` ``[n_days]``.
    """
    p = climate.p_clear[month]
    lam = climate.clear_persistence
    p_clear_after_clear = p + (1.0 - p) * lam
    p_clear_after_cloudy = p * (1.0 - lam)
    u = draws["chain"]

    def step(clear, inputs):
        u_d, p_cc, p_oc = inputs
        clear = u_d < jnp.where(clear, p_cc, p_oc)
        return clear, clear

    clear0 = u[0] < p[0]
    _, clear = jax.lax.scan(step, clear0, (u[1:], p_clear_after_clear[1:], p_clear_after_cloudy[1:]))
    clear = jnp.concatenate([clear0[None], clear])
    # Beta(a, b) = G_a / (G_a + G_b) in both states at once: alpha = (a_clear, b_clear, a_cloudy, b_cloudy).
    a_clear, b_clear = beta_shape(climate.clear_mean[month], climate.clear_sd[month])
    a_cloudy, b_cloudy = beta_shape(climate.cloudy_mean[month], climate.cloudy_sd[month])
    alpha = jnp.broadcast_to(jnp.stack([a_clear, b_clear, a_cloudy, b_cloudy])[..., None],
                             draws["gamma_boost"].shape)
    g = gamma_from_draws(draws["gamma_normal"], draws["gamma_uniform"], draws["gamma_boost"], alpha)
    candidates = K_MAX * jnp.where(clear, _beta_from_gammas(g[0], g[1]), _beta_from_gammas(g[2], g[3]))
    # Typical month: per (year, month), the candidate whose irradiation-weighted index is closest.
    weighted = jax.ops.segment_sum(candidates * clear_sky_daily[:, None], seg, n_segments)
    weight = jax.ops.segment_sum(clear_sky_daily, seg, n_segments)
    distance = jnp.abs(weighted / weight[:, None] - climate.k_mean[seg_month][:, None])
    best = jnp.argmin(distance, axis=1)
    return jnp.take_along_axis(candidates, best[seg][:, None], axis=1)[:, 0]
