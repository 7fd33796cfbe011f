"""Many instances on several devices: a stacked pytree's leading axis split across them (`jax.sharding`).

jbc vectorises over instances with `jax.vmap` over stacked pytrees (models
from `jbc.models.lss_nl.stack`, plant parameters, weather seeds). On
several GPUs (or CPU devices), `shard_instances` places such a stack with
its leading axis split over the devices; a jitted, vmapped computation on
it then runs each device's share there (XLA's partitioner follows the
inputs' sharding) and gives the same numbers as on one device::

    models = shard_instances(stack([m1, m2, m3, m4]))       # 2 devices: 2 instances each
    y, z = jax.jit(jax.vmap(lambda m: m.predict(x0, u)))(models)

The instance count must be a multiple of the device count. On a CPU,
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set before JAX
starts) makes N devices to try it with.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["AXIS", "instance_sharding", "shard_instances"]

#: The mesh axis name of the instances.
AXIS = "instances"


def instance_sharding(devices=None) -> NamedSharding:
    """The sharding that splits a leading axis over ``devices`` (default: all of `jax.devices`)."""
    devices = list(jax.devices() if devices is None else devices)
    return NamedSharding(Mesh(np.array(devices), (AXIS,)), PartitionSpec(AXIS))


def shard_instances(tree, devices=None, *, axes=None):
    """``tree`` (every leaf with the same leading instance axis) placed with that axis split over ``devices``.

    ``axes``: a tree like ``tree`` of 0 (the leaf has the instance axis) and ``None`` (the leaf is shared
    by every instance and copied to each device), as `jax.vmap`'s ``in_axes``; default: all 0.

    Raises:
      ValueError: leaves disagree on the leading axis, or it is not a multiple of the device count.
    """
    sharding = instance_sharding(devices)
    n_dev = sharding.mesh.size
    placement, leaves = sharding, jax.tree_util.tree_leaves(tree)
    if axes is not None:
        copied = NamedSharding(sharding.mesh, PartitionSpec())
        is_none = lambda x: x is None  # noqa: E731 - a None in ``axes`` is a leaf, as in vmap's in_axes
        placement = jax.tree_util.tree_map(lambda ax, _: copied if ax is None else sharding, axes, tree,
                                           is_leaf=is_none)
        treedef = jax.tree_util.tree_structure(axes, is_leaf=is_none)
        subtrees = treedef.flatten_up_to(tree)
        leaves = [x for ax, sub in zip(jax.tree_util.tree_leaves(axes, is_leaf=is_none), subtrees, strict=True)
                  if ax is not None for x in jax.tree_util.tree_leaves(sub)]
    sizes = {np.shape(x)[0] if np.ndim(x) else None for x in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"shard_instances: expected every leaf with one leading instance axis, got leading sizes "
                         f"{sorted(s for s in sizes if s is not None)}" + (" and scalars" if None in sizes else ""))
    (n,) = sizes
    if n % n_dev:
        raise ValueError(f"shard_instances: {n} instances do not split over {n_dev} devices; expected a multiple "
                         f"of {n_dev}")
    return jax.device_put(tree, placement)
