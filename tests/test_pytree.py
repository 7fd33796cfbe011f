"""The contract of `jbc.pytree.Struct`, the one pytree base of jbc."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc._validation import check_range
from jbc.pytree import Struct, digest, static_field
from jbc.sims.plant import default_params
from tests.helpers import assert_allclose

CHECKED: list[str] = []  # every run of `Band.__check_init__`, by label


class Celsius(Struct):
    value: jax.Array

    def kelvin(self):
        return self.value + 273.15


class Fahrenheit(Struct):
    value: jax.Array

    def kelvin(self):
        return (self.value - 32.0) * 5.0 / 9.0 + 273.15


class Band(Struct):
    low: jax.typing.ArrayLike
    high: jax.typing.ArrayLike
    label: str = static_field(default="band")

    def __check_init__(self) -> None:
        CHECKED.append(self.label)
        check_range("Band", "low", self.low, -100.0, 100.0)
        if np.any(np.asarray(self.low) > np.asarray(self.high)):
            raise ValueError(f"Band.high: expected >= low ({self.low}), got {self.high}")


class Outer(Struct):
    bands: tuple[Band, ...]
    scale: jax.typing.ArrayLike = 1.0

    def __check_init__(self) -> None:
        check_range("Outer", "scale", self.scale, 0.0, 10.0)


@pytest.fixture(autouse=True)
def _reset_checks():
    CHECKED.clear()


def test_classes_with_equal_leaves_get_their_own_programs():
    traces = []

    @jax.jit
    def kelvin(t):
        traces.append(type(t).__name__)  # runs once per trace
        return t.kelvin()

    x = jnp.asarray(50.0)
    assert_allclose(kelvin(Celsius(x)), 323.15)
    assert_allclose(kelvin(Fahrenheit(x)), 283.15)
    assert_allclose(kelvin(Celsius(x + 1.0)), 324.15)  # cached: no new trace
    assert_allclose(kelvin(Fahrenheit(x + 9.0)), 288.15)
    assert traces == ["Celsius", "Fahrenheit"]
    ts = jax.tree_util.tree_structure
    assert ts(Celsius(x)) != ts(Fahrenheit(x))
    assert ts(Celsius(x)) == ts(Celsius(x + 1.0))


def test_replace_returns_a_validated_copy():
    b = Band(1.0, 2.0)
    c = b.replace(high=5.0)
    assert isinstance(c, Band) and c is not b
    assert (b.high, c.high, c.low, c.label) == (2.0, 5.0, 1.0, "band")
    with pytest.raises(ValueError, match=r"Band.high: expected >= low \(1.0\), got -1.0"):
        b.replace(high=-1.0)


def test_check_runs_at_construction():
    Band(1.0, 2.0, label="ok")
    assert CHECKED == ["ok"]
    with pytest.raises(ValueError, match=r"Band.low: expected finite values in \[-100.0, 100.0\], got 200.0"):
        Band(200.0, 300.0)
    with pytest.raises(ValueError, match="Band.high"):
        Band(jnp.array([1.0, 3.0]), jnp.array([2.0, 2.0]))


def test_no_check_under_transformations():
    # Every band built or rebuilt below is invalid (low > high); none of them raises.
    def make(low):
        return Band(low, 0.0, label="traced")

    assert_allclose(jax.jit(lambda lo: make(lo).low)(5.0), 5.0)
    assert_allclose(jax.vmap(lambda lo: make(lo).low)(jnp.array([5.0, 6.0])), [5.0, 6.0])
    assert_allclose(jax.grad(lambda lo: make(lo).low ** 2)(5.0), 10.0)
    valid = Band(1.0, 2.0, label="made")
    flipped = jax.tree_util.tree_map(lambda x: -x, valid)  # rebuilt from leaves: low -1 > high -2
    assert_allclose(jax.jit(lambda b: b.replace(high=b.low - 1.0).high)(valid), 0.0)
    assert CHECKED == ["made"]
    # An object with any traced leaf is not checked, even where other leaves are concrete.
    assert_allclose(jax.jit(lambda lo: Band(lo, -50.0, label="mixed").high)(1.0), -50.0)
    assert CHECKED == ["made"]
    with pytest.raises(ValueError, match="Band.high"):
        flipped.validate()


def test_validate_checks_nested_structs_and_returns_self():
    outer = Outer((Band(1.0, 2.0, label="a"), Band(3.0, 4.0, label="b")))
    assert CHECKED == ["a", "b"]  # the container checks its own fields only
    assert outer.validate() is outer
    assert CHECKED == ["a", "b", "a", "b"]
    broken = jax.tree_util.tree_map(lambda x: x * 1000.0, outer)  # band a: low 1000
    with pytest.raises(ValueError, match="Band.low"):
        broken.validate()
    with pytest.raises(ValueError, match="Outer.scale"):
        outer.replace(scale=-1.0)


def test_static_fields_live_in_the_treedef():
    traces = []

    @jax.jit
    def width(b):
        traces.append(b.label)
        return b.high - b.low

    assert_allclose(width(Band(1.0, 2.0, label="a")), 1.0)
    assert_allclose(width(Band(1.0, 4.0, label="a")), 3.0)
    assert_allclose(width(Band(1.0, 2.0, label="b")), 1.0)
    assert traces == ["a", "b"]
    assert len(jax.tree_util.tree_leaves(Band(1.0, 2.0))) == 2
    ts = jax.tree_util.tree_structure
    assert ts(Band(1.0, 2.0, label="a")) != ts(Band(1.0, 2.0, label="b"))


def test_key_paths_name_the_fields():
    outer = Outer((Band(1.0, 2.0),), scale=2.0)
    flat, _ = jax.tree_util.tree_flatten_with_path(outer)
    paths = [jax.tree_util.keystr(p) for p, _ in flat]
    assert paths == [".bands[0].low", ".bands[0].high", ".scale"]


def test_post_init_is_refused():
    with pytest.raises(TypeError, match="__check_init__"):
        class Bad(Struct):  # noqa: F841
            x: float

            def __post_init__(self) -> None:
                pass


def test_plant_params_with_a_wrong_shape_name_the_field():
    p = default_params()
    with pytest.raises(ValueError, match=r"EnvelopeParams.c_air_j_per_k: expected shape \[8\], got \[7\]"):
        p.replace(envelope=p.envelope.replace(c_air_j_per_k=p.envelope.c_air_j_per_k[:7]))
    with pytest.raises(ValueError, match=r"TankParams.heater_w: expected shape \[\], got \[2\]"):
        p.tanks.replace(heater_w=jnp.ones(2))
    with pytest.raises(ValueError, match="PlantParams.switch_width_k"):
        p.replace(switch_width_k=-0.1)
    # Rebuilt from leaves (no construction), the same mistake is caught by validate().
    leaves, treedef = jax.tree_util.tree_flatten(p)
    bad = jax.tree_util.tree_unflatten(treedef, [x[:7] if np.shape(x) == (8,) else x for x in leaves])
    with pytest.raises(ValueError, match=r"EnvelopeParams.c_air_j_per_k: expected shape \[8\], got \[7\]"):
        bad.validate()
    assert p.validate() is p


def test_digest_identifies_structure_and_leaves():
    """`digest` (the runner's checkpoints and kept runs compare by it): equal trees agree, in any process; a
    changed leaf value, dtype, shape, class or ``extra`` changes it. Its bytes are pinned for one leaf, so a
    change of the function (which would orphan every checkpoint written so far) fails here."""
    a = Celsius(jnp.asarray([1.0, 2.0], jnp.float64))
    assert digest(a, extra="x") == digest(Celsius(np.array([1.0, 2.0])), extra="x")
    others = [digest(Celsius(jnp.asarray([1.0, 2.5], jnp.float64)), extra="x"),
              digest(Celsius(jnp.asarray([1.0, 2.0], jnp.float32)), extra="x"),
              digest(Celsius(jnp.asarray([[1.0, 2.0]], jnp.float64)), extra="x"),
              digest(Fahrenheit(jnp.asarray([1.0, 2.0], jnp.float64)), extra="x"),
              digest(a, extra="y"), digest(a, a, extra="x")]
    assert len({digest(a, extra="x"), *others}) == 1 + len(others)
    assert digest() == hashlib.sha256(b"").hexdigest()
    by_hand = hashlib.sha256(b"x" + b"PyTreeDef(*)" + b"float64()" + np.float64(1.0).tobytes()).hexdigest()
    assert digest(np.float64(1.0), extra="x") == by_hand
