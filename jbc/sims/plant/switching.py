"""On/off switching of the low-level controllers (thermostats, tank and heater hysteresis).

Two semantics occur in the IDF, both with the previous state ``prev`` in
{0, 1}:

- `keep_on_below` (the EMS program ``HeatingControlStrategy2``): on while
  ``x <= off_level`` if it was on; switched on only once ``x < on_level``
  (``on_level < off_level``).
- `deadband` (EnergyPlus' own water-heater and source-side thermostats): on
  when ``x < low``, off when ``x >= high``, unchanged in between.

With ``width == 0`` (static) the switches are exact. With ``width > 0``
each switch is replaced by its mean duty cycle, a memoryless logistic of
that width around the middle of the band, ``sigmoid((mid - x) / width)``:
a proportional controller, smooth in ``x`` and in the parameters, for
gradient-based fitting. (A logistic that keeps the memory ``prev`` makes
the tangent dynamics unstable: the gradients of long runs explode.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def below(x, level, width: float = 0.0):
    """1 where ``x < level`` (exact) or its logistic relaxation."""
    if width == 0.0:
        return (x < level).astype(jnp.result_type(x, float))
    return jax.nn.sigmoid((level - x) / width)


def _at_most(x, level, width: float):
    if width == 0.0:
        return (x <= level).astype(jnp.result_type(x, float))
    return jax.nn.sigmoid((level - x) / width)


def keep_on_below(prev, x, on_level, off_level, width: float = 0.0):
    """EMS hysteresis: ``prev * [x <= off_level] + (1 - prev) * [x < on_level]``."""
    if width != 0.0:
        return jax.nn.sigmoid((0.5 * (on_level + off_level) - x) / width)
    return prev * _at_most(x, off_level, width) + (1.0 - prev) * below(x, on_level, width)


def deadband(prev, x, low, high, width: float = 0.0):
    """Thermostat with deadband: on below ``low``, off at or above ``high``, else ``prev``."""
    if width != 0.0:
        return jax.nn.sigmoid((0.5 * (low + high) - x) / width)
    on = below(x, low, width)
    stay = below(x, high, width)
    return on + (1.0 - on) * prev * stay


def any_on(flags, width: float = 0.0):
    """1 if any flag is on; with ``width > 0`` the probability-style union ``1 - prod(1 - f)``."""
    if width == 0.0:
        return (jnp.max(flags) > 0.5).astype(jnp.result_type(flags, float))
    return 1.0 - jnp.prod(1.0 - flags)
