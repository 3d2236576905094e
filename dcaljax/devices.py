"""Host devices: use every core, and shard a batch over whatever devices exist.

JAX on CPU shows one device, and a vmapped batch then runs on about one core. Asking for as
many host devices as cores (before JAX's backend starts) and sharding the batch axis over
them runs the batch on all of them (benchmarks/RESULTS.md, *Throughput*). The library never
changes a user's JAX configuration by itself: programs call `use_cpu_devices` first thing;
library functions only shard over `jax.devices()` as they find them.

    import dcaljax as dj
    dj.use_cpu_devices()          # before any JAX computation: os.cpu_count() host devices
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .checks import MAX_PER_CORE, max_cpu_devices, positive_int


def _started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume not started
        return False


def use_cpu_devices(n: int | None = None) -> int:
    """Ask JAX for n host (CPU) devices (default: the number of cores); returns the number JAX
    will show. Call before the first JAX computation: once the backend has started the count is
    fixed, and a different n raises RuntimeError (the count it has is returned when equal).
    ValueError for n above `max_cpu_devices()` (a count the machine cannot honour: every batch
    would be padded to n runs)."""
    n = (os.cpu_count() or 1) if n is None else n
    positive_int(n, "the number of devices")
    if n > max_cpu_devices():
        raise ValueError(
            f"{n} host devices is more than this machine can run: at most {max_cpu_devices()} "
            f"({MAX_PER_CORE} per core, {os.cpu_count() or 1} cores; one per core, the default, is the fastest)"
        )
    if _started():
        have = len(jax.devices("cpu"))
        if have != n:
            raise RuntimeError(
                f"JAX has already started with {have} CPU device(s); call use_cpu_devices({n}) "
                "before the first JAX computation"
            )
        return have
    jax.config.update("jax_num_cpu_devices", int(n))
    return int(n)


def batch_sharding(n: int, devices=None) -> NamedSharding | None:
    """A NamedSharding of a leading batch axis of size n over the most devices that divide n
    (None when that is one device: no sharding needed)."""
    devices = list(devices or jax.devices())
    k = max(d for d in range(1, len(devices) + 1) if n % d == 0)
    if k == 1:
        return None
    return NamedSharding(Mesh(np.array(devices[:k]), ("batch",)), PartitionSpec("batch"))


def shard_batch(tree, n: int, devices=None):
    """tree with every array leaf of leading size n placed along the batch sharding (others
    replicated); tree unchanged on one device. Values are unchanged: only their placement."""
    sh = batch_sharding(n, devices)
    if sh is None:
        return tree
    rep = NamedSharding(sh.mesh, PartitionSpec())

    def put(a):
        if not hasattr(a, "shape"):
            return a
        return jax.device_put(a, sh if a.ndim and a.shape[0] == n else rep)

    return jax.tree_util.tree_map(put, tree)


def pad_index(n: int, size: int, start: int = 0) -> np.ndarray:
    """Indices start .. start + size - 1 into a batch of n runs, those past its end repeating the
    last run: the padding that makes a batch a multiple of the device count (dropped after)."""
    return np.minimum(np.arange(start, start + size), n - 1)


def put_batch(tree, sharding: NamedSharding | None):
    """tree's leaves (leading batch axis) placed along `sharding` (None: the default device).
    Host (numpy) leaves are placed shard by shard, which also works across processes."""

    def put(a):
        if sharding is not None and isinstance(a, np.ndarray):
            return jax.make_array_from_callback(a.shape, sharding, lambda ix: a[ix])
        return jax.device_put(a, sharding)

    return jax.tree_util.tree_map(put, tree)
