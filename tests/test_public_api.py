"""The public surface of ``jbc`` is pinned: changing it is a decision, not an accident."""

import jbc


def test_public_names():
    assert sorted(jbc.__all__) == sorted([
        "BARCELONA", "CHANNELS", "CONTROLS", "DISTURBANCES", "ENERGYPLUS_PV", "Location", "MODEL_INPUTS",
        "OUTPUTS", "PAPER_PV", "PVSystem", "Trajectory", "Weather", "poa_irradiance", "pv_power", "read_epw",
        "solar_position", "synthetic_weather", "write_epw",
    ])
    for name in jbc.__all__:
        assert getattr(jbc, name) is not None


def test_import_leaves_jax_config_alone():
    import subprocess
    import sys

    code = "import jax, jbc; import jax.numpy as jnp; print(jnp.ones(1).dtype)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "float32"
