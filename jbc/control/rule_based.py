"""Rule-based controllers RB 19, 19.5, 20 and 21 (paper appendix A.1).

Fixed zone setpoints, tank setpoints of 40 degC, and a heat-pump supply
setpoint from a heating curve of the last observed outdoor temperature.
The default curve is the one the EnergyPlus traces in ``energym/`` used,
``clip(55 - 0.75 * t_out, 40, 55)``, so both plants can be compared under
one controller.
"""

from __future__ import annotations

from dataclasses import field

import jax
import jax.numpy as jnp
import numpy as np

from jbc._validation import check_array, check_range
from jbc.constraints import AdmissibleSet
from jbc.control.protocol import Forecast, Observation, StepInfo
from jbc.pytree import Struct
from jbc.signals import CHANNELS


class HeatingCurve(Struct):
    """``sp_hp = clip(offset_c + slope * t_out, low_c, high_c)`` (degC).

    Attributes:
      offset_c: supply temperature at 0 degC outdoors, degC.
      slope: change of supply per degree outdoors, K/K, in [-5, 0].
      low_c, high_c: the clip, within the ``sp_hp`` range [40, 55] degC, ``low_c <= high_c``.
    """

    offset_c: jax.typing.ArrayLike = 55.0
    slope: jax.typing.ArrayLike = -0.75
    low_c: jax.typing.ArrayLike = 40.0
    high_c: jax.typing.ArrayLike = 55.0

    def __call__(self, t_out):
        return jnp.clip(self.offset_c + self.slope * t_out, self.low_c, self.high_c)

    def __check_init__(self) -> None:
        hp = CHANNELS["sp_hp"]
        check_array("HeatingCurve", "offset_c", self.offset_c)
        check_range("HeatingCurve", "slope", self.slope, -5.0, 0.0)
        check_range("HeatingCurve", "low_c", self.low_c, hp.low, hp.high)
        check_range("HeatingCurve", "high_c", self.high_c, hp.low, hp.high)
        if np.any(np.asarray(self.low_c) > np.asarray(self.high_c)):
            raise ValueError(f"HeatingCurve.low_c: expected <= high_c ({self.high_c}), got {self.low_c}")


class RuleBased(Struct):
    """A rule-based controller; pure JAX, so the closed loop can be jitted.

    As in the paper, nothing keeps ``sp_tank <= sp_hp - 5`` when the curve
    reaches its low end (40 degC supply with 40 degC tanks, above 20 degC
    outdoors): the controllers are applied unchanged, within the setpoint
    ranges only (``admissible``, which `run_closed_loop` uses by default;
    the EnergyPlus traces of the paper's set-up were run so too).

    Attributes:
      zone_setpoint_c: the four apartment thermostat setpoints (or one for all), degC, in [19, 25].
      tank_setpoint_c: the four tank bottom setpoints (or one for all), degC, in [35, 50].
      curve: heat-pump supply heating curve.

    ``name`` ("RB 20") is derived from the setpoints, not stored as a static
    field, so the four controllers share one compiled closed loop.
    """

    zone_setpoint_c: jax.typing.ArrayLike = 20.0
    tank_setpoint_c: jax.typing.ArrayLike = 40.0
    curve: HeatingCurve = field(default_factory=HeatingCurve)

    horizon = 0
    jittable = True
    #: The paper's rule-based actions are applied unchanged: ranges only, no tank rule.
    admissible = AdmissibleSet(tank_hp_margin_k=None)

    @property
    def name(self) -> str:
        zones = jnp.atleast_1d(jnp.asarray(self.zone_setpoint_c))
        return "RB " + "/".join(f"{float(z):g}" for z in zones)

    def init(self):
        return ()

    def act(self, state, observation: Observation, forecast: Forecast):
        return self.controls(observation["t_out"]), state, StepInfo()

    def controls(self, t_out_last):
        """The controls ``[..., 9]`` for last observed outdoor temperatures ``[...]`` (degC).

        The controller reads nothing else, so a whole open-loop sequence is
        ``controls(t_out at the end of each previous block)``.
        """
        sp_hp = self.curve(jnp.asarray(t_out_last))
        shape = sp_hp.shape
        zones = jnp.broadcast_to(jnp.asarray(self.zone_setpoint_c, sp_hp.dtype), shape + (4,))
        tanks = jnp.broadcast_to(jnp.asarray(self.tank_setpoint_c, sp_hp.dtype), shape + (4,))
        return jnp.concatenate([zones, tanks, sp_hp[..., None]], axis=-1)

    def __check_init__(self) -> None:
        for name, channel in (("zone_setpoint_c", "sp_zone_1"), ("tank_setpoint_c", "sp_tank_1")):
            c = CHANNELS[channel]
            check_range("RuleBased", name, getattr(self, name), c.low, c.high)


def rule_based(setpoint_c: float) -> RuleBased:
    """RB with the given zone setpoint (19, 19.5, 20, 21 in the paper)."""
    return RuleBased(zone_setpoint_c=float(setpoint_c))


#: The paper's four rule-based controllers, by CLI name.
RULE_BASED = {f"rb{str(sp).replace('.', '_').removesuffix('_0')}": rule_based(sp) for sp in (19.0, 19.5, 20.0, 21.0)}


def open_loop_controls(controller: RuleBased, t_out, substeps: int) -> jax.Array:
    """The controls ``[K, 9]`` a rule-based controller applies over outdoor temperatures ``t_out [N]``.

    ``t_out`` is sampled every plant step from the start of block 0; block
    ``k`` sees the value at the end of block ``k - 1`` (the first value for
    block 0), as in the closed loop. ``K = N // substeps``.
    """
    t_out = jnp.asarray(t_out)
    k = t_out.shape[0] // substeps
    t_prev = jnp.concatenate([t_out[:1], t_out[substeps - 1:substeps * k - 1:substeps]])[:k]
    return controller.controls(t_prev)
