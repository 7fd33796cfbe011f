"""jbc: JAX building control.

A differentiable residential building, predictive models identified from
its data, and model-predictive control, after Schubnel et al. (2020),
"State space models for building control: how deep should you go?".
"""

__version__ = "0.1.0"
