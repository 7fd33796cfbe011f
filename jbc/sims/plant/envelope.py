"""Building envelope: eight zones of two nodes (air, mass), an implicit step, solar gains.

State ``x = (T_air[8], T_mass[8])`` (degC). With capacities ``C`` and the
conductance network ``K`` (Laplacian of the internal couplings plus the
diagonal ``h`` of the conductances to outdoors),

    C dx/dt = -K x + h T_out + q,

``q`` the heat flows into the nodes (W). The step is backward Euler over
``dt``: ``(C/dt + K) x' = C x / dt + h T_out + q``, unconditionally stable
(the air nodes' time constants are ~40 min against a 3 min step) and
exactly conservative: ``sum C (x' - x) = dt (sum q + sum h (T_out - x'))``
to rounding, which is how the plant keeps its energy books.

Couplings: air-outdoor (infiltration, glazing), mass-outdoor (facades, roof,
the slab over outdoor air), air-mass per zone, day-night partition per apartment (air-air)
and the slab between a zone and the one above (mass-mass: each half of the
heavy slab sits in its zone's mass node, so heat crosses it through both).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc.sims import solar
from jbc.sims.plant.params import EnvelopeParams
from jbc.pytree import Struct

N_ZONES = 8
N_NODES = 2 * N_ZONES

# Index pairs of the internal couplings (node indices into x).
_DAY_NIGHT = np.array([(2 * i, 2 * i + 1) for i in range(4)])
_FLOOR = np.array([(N_ZONES + j, N_ZONES + j + 2) for j in range(6)])  # mass node to the mass node above
_AIR_MASS = np.array([(j, N_ZONES + j) for j in range(N_ZONES)])


def _laplacian(pairs: np.ndarray, g: jax.Array, n: int) -> jax.Array:
    """``sum g_k (e_i - e_j)(e_i - e_j)^T`` over the pairs ``(i, j)``."""
    i, j = pairs[:, 0], pairs[:, 1]
    K = jnp.zeros((n, n), dtype=g.dtype)
    K = K.at[i, i].add(g).at[j, j].add(g).at[i, j].add(-g).at[j, i].add(-g)
    return K


def network(env: EnvelopeParams) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Capacities ``C [16]`` (J/K), conductance matrix ``K [16, 16]`` and ``h [16]`` (W/K)."""
    C = jnp.concatenate([env.c_air_j_per_k, env.c_mass_j_per_k])
    h = jnp.concatenate([env.h_inf_w_per_k + env.h_win_w_per_k,
                         env.h_opaque_w_per_k + env.h_roof_w_per_k + env.h_exposed_floor_w_per_k])
    K = (_laplacian(_AIR_MASS, env.h_air_mass_w_per_k, N_NODES)
         + _laplacian(_DAY_NIGHT, env.h_day_night_w_per_k, N_NODES)
         + _laplacian(_FLOOR, env.h_floor_w_per_k, N_NODES)
         + jnp.diag(h))
    return C, K, h


class EnvelopeOperator(Struct):
    """The backward-Euler step for one ``dt``, factorised once.

    ``W @ [x; q; T_out]`` gives ``x' = A x + B q + b T_out`` (rows 0-15) and
    the heat gained from outdoors over the step ``sum h (T_out - x')`` (row
    16), with ``M = (C/dt + K)^-1``, ``A = M C / dt``, ``B = M``, ``b = M h``.

    Attributes:
      W: ``[17, 33]``.
      c: ``[16]`` capacities (J/K), for the energy books.
      h: ``[16]`` conductances to outdoors (W/K).
    """

    W: jax.Array
    c: jax.Array
    h: jax.Array


def operator(env: EnvelopeParams, dt: float) -> EnvelopeOperator:
    """Factorise the implicit step (one 16 x 16 inverse; differentiable in the parameters)."""
    C, K, h = network(env)
    M = jnp.linalg.inv(jnp.diag(C / dt) + K)
    M = 0.5 * (M + M.T)  # symmetric by construction; remove rounding asymmetry
    X = jnp.concatenate([M * (C / dt)[None, :], M, (M @ h)[:, None]], axis=1)  # x' rows, [16, 33]
    e_out = jnp.concatenate([jnp.zeros(2 * N_NODES, h.dtype), jnp.sum(h)[None]])
    W = jnp.concatenate([X, (e_out - h @ X)[None, :]], axis=0)
    return EnvelopeOperator(W=W, c=C, h=h)


def step(op: EnvelopeOperator, x: jax.Array, t_out, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One implicit step from node temperatures ``x [16]``, outdoor ``t_out``, heat ``q [16]`` (W).

    Returns ``(x' [16], heat gained from outdoors over the step, W)``.
    """
    y = op.W @ jnp.concatenate([x, q, jnp.atleast_1d(t_out)])
    return y[:N_NODES], y[N_NODES]


def solar_gains_w(env: EnvelopeParams, weather, *, sky=solar.Perez()) -> tuple[jax.Array, jax.Array]:
    """Solar heat per zone, W: through the windows and absorbed by opaque surfaces.

    Windows: ``shgc iam f_shade A G_poa`` with ``G_poa`` the plane-of-array
    irradiance on the vertical window plane (`jbc.sims.solar.poa_irradiance`,
    Perez sky, albedo 0.2). Opaque: sol-air ``aperture G`` on the north and
    west facades and the roof (``G = ghi``).

    Args:
      env: `EnvelopeParams`.
      weather: `jbc.sims.weather.Weather` ``[N]`` (interval means).

    Returns:
      ``(q_window [N, 8], q_opaque [N, 8])``, W.
    """
    position = solar.weather_solar_position(weather)
    days, _ = np.divmod(weather.times_s() - 0.5 * weather.step_s, 86400.0)
    dtype = jnp.result_type(weather.ghi)
    dni_extra = solar.extraterrestrial_normal(jnp.asarray(days, dtype))
    return _solar_gains(env, position, weather.dni, weather.ghi, weather.dhi, dni_extra, sky)


# One program per length: run op by op, every primitive of the vmapped plane-of-array model compiled anew
# for each new length (2-3 s of a simulation's set-up, measured).
@jax.jit
def _solar_gains(env, position, dni, ghi, dhi, dni_extra, sky):
    def vertical(azimuth):
        return solar.poa_irradiance(90.0, azimuth, position, dni, ghi, dhi,
                                    dni_extra=dni_extra, sky=sky, albedo=0.2).poa_global

    g_win = jax.vmap(vertical, out_axes=1)(env.window_azimuth_deg)  # [N, 8]
    q_win = env.shgc * env.iam * env.f_shade * env.window_area_m2[None, :] * g_win
    g_north, g_west = vertical(0.0), vertical(270.0)
    g_faces = jnp.stack([g_north, g_west, ghi], axis=-1)  # [N, 3]
    q_opaque = g_faces @ env.opaque_aperture_m2.T
    return q_win, q_opaque
