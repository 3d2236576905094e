"""Floating-point precision: the programs choose float64, the library only checks.

JAX computes in float32 unless `jax_enable_x64` is on. The numbers of this project (the
paper's tables, the tuner's gains, Monte Carlo) are float64 ones: a program turns x64 on
first thing, before any JAX computation, with

    import dcaljax as dj
    dj.use_x64()            # = jax.config.update("jax_enable_x64", True)

`import dcaljax` itself leaves JAX's configuration alone. Without x64 everything runs in
float32 (it works, with float32's round-off: the numbers are not the float64 ones); asking
for float64 explicitly (`simulate(..., dtype=jnp.float64)`) without x64 is refused rather
than silently truncated. The environment variable JAX_ENABLE_X64=1 (read by JAX when it is
imported) does the same as `use_x64()`.
"""

from __future__ import annotations

import jax
import numpy as np


def use_x64(enable: bool = True) -> bool:
    """Turn JAX's float64 mode on (or off); call it before the first JAX computation of a
    program. Returns the mode now in force."""
    jax.config.update("jax_enable_x64", bool(enable))
    return x64()


def x64() -> bool:
    """Whether JAX computes in float64 (jax_enable_x64 on)."""
    return bool(jax.config.jax_enable_x64)


FLOATS = ("float32", "float64")  # what the library computes in


def check_dtype(dtype, name: str = "dtype"):
    """ValueError naming the dtype given unless it is float32 or float64 (an integer or other
    type would reach the kinematics truncated), or for float64 while x64 is off (JAX would
    truncate it to float32)."""
    if dtype is None:
        return dtype
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"{name} {dtype!r} is not a dtype; pass jnp.float32 or jnp.float64") from None
    if dt.name not in FLOATS:
        raise ValueError(
            f"{name} {dt.name} is not a floating-point type the simulator computes in; pass float32 or float64"
        )
    if dt == np.float64 and not x64():
        raise ValueError(
            f"{name} float64 needs JAX's x64 mode: call dcaljax.use_x64() (or "
            "jax.config.update('jax_enable_x64', True)) first thing in the program"
        )
    return dtype
