"""The one pytree base of jbc: every parameter, state, model and result class derives from `Struct`.

    class HeatingCurve(Struct):
        offset_c: jax.typing.ArrayLike = 55.0
        slope: jax.typing.ArrayLike = -0.75
        name: str = static_field(default="curve")

        def __check_init__(self):
            check_range("HeatingCurve", "slope", self.slope, -5.0, 0.0)

A subclass is

- a frozen dataclass (its fields are declared as annotations, as usual);
- registered once as a keyed pytree node whose type is the class itself,
  so treedefs of two classes never compare equal, even with the same
  leaves (jaxlib 0.10.2 compares two `jax.tree_util.register_dataclass`
  classes with equal leaf counts and static fields as equal, and a jit
  cache lookup can then run one class's program on the other). Fields
  marked with `static_field` (or ``metadata={"static": True}``) are part
  of the treedef and must be hashable; every other field is a child;
- given ``replace(**changes)`` (`dataclasses.replace`);
- validated at construction: ``__check_init__`` (override it; it raises
  ``ValueError`` naming the field) runs after ``__init__`` when no leaf is
  a tracer, so a bad value is refused where it is made and never inside
  ``jit``/``vmap``/``grad``, where JAX rebuilds objects from leaves
  without calling ``__init__``. `validate` runs the checks on demand
  (after a ``tree_map``, say) on the object and every `Struct` inside
  it, innermost first, and returns the object; a container's
  ``__check_init__`` checks its own fields only.

Subclasses are leaves in the design sense: interfaces are
`typing.Protocol`s, not base classes with behaviour to override.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any, TypeVar

import jax
import numpy as np

from jbc._validation import is_concrete

__all__ = ["Struct", "digest", "static_field"]

T = TypeVar("T", bound="Struct")


def static_field(**kwargs) -> Any:
    """A `dataclasses.field` that is static: part of the treedef (hashable), not a leaf."""
    metadata = dict(kwargs.pop("metadata", None) or {})
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def _register(cls) -> None:
    fields = dataclasses.fields(cls)
    children = tuple(f.name for f in fields if not f.metadata.get("static", False))
    statics = tuple(f.name for f in fields if f.metadata.get("static", False))
    keys = tuple(jax.tree_util.GetAttrKey(n) for n in children)

    def flatten_with_keys(obj):
        return (tuple(zip(keys, (getattr(obj, n) for n in children))),
                tuple(getattr(obj, n) for n in statics))

    def flatten(obj):
        return tuple(getattr(obj, n) for n in children), tuple(getattr(obj, n) for n in statics)

    def unflatten(aux, leaves):
        # JAX rebuilds objects with tracers, None or sentinels as leaves: no __init__, no checks.
        obj = object.__new__(cls)
        for n, v in zip(children, leaves):
            object.__setattr__(obj, n, v)
        for n, v in zip(statics, aux):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten_func=flatten)


def _structs(obj: "Struct"):
    """The `Struct` objects in ``obj``'s fields (at any depth, through any containers), then ``obj``."""
    for f in dataclasses.fields(obj):
        if f.metadata.get("static", False):
            continue
        for child in jax.tree_util.tree_leaves(getattr(obj, f.name), is_leaf=lambda x: isinstance(x, Struct)):
            if isinstance(child, Struct):
                yield from _structs(child)
    yield obj


class Struct:
    """Base of every jbc pytree class (module docstring)."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "__post_init__" in cls.__dict__:
            raise TypeError(f"{cls.__name__}: define __check_init__ for validation, not __post_init__")
        dataclasses.dataclass(frozen=True)(cls)
        _register(cls)

    def __post_init__(self) -> None:
        if is_concrete(self):
            self.__check_init__()

    def __check_init__(self) -> None:
        """Validate the fields (raise ``ValueError`` naming the field); runs only on concrete values."""

    def validate(self: T) -> T:
        """Run ``__check_init__`` of ``self`` and of every `Struct` inside it, innermost first; returns ``self``.

        Each object's check is skipped where one of its leaves is traced.
        """
        for node in _structs(self):
            if is_concrete(node):
                node.__check_init__()
        return self

    def replace(self: T, **changes) -> T:
        """A copy with ``changes`` (validated like any new instance)."""
        return dataclasses.replace(self, **changes)


def digest(*trees, extra: str = "") -> str:
    """SHA-256 (hex) of ``trees``: each one's structure (its treedef) and every leaf's dtype, shape and bytes,
    after ``extra``. What identifies a run's inputs (the runner's checkpoints, a kept run's ``run`` record):
    equal trees give equal digests in every process; a changed leaf, dtype, shape or structure changes it.
    Leaves must be concrete (not traced)."""
    h = hashlib.sha256(extra.encode())
    for tree in trees:
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        h.update(str(treedef).encode())
        for leaf in leaves:
            a = np.asarray(leaf)
            h.update(str(a.dtype).encode() + str(a.shape).encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()
