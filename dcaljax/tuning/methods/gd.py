"""Projected gradient descent of fixed length in a box: u' = clip(u - lr g / |g|, lo, hi)
(forward- or reverse-mode gradients); a proposal that is not finite or does not lower the loss
is refused and lr halved. For smooth losses on bounded parameters (the model calibration)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .base import Eval, finite, floats

DEFAULTS = dict(lr=0.05, grad="forward", lo=0.0, hi=1.0)


def init(obj, u0, opts):
    u0 = np.asarray(u0, np.float64)
    loss, g, t = obj.value_and_grad(opts["grad"])(u0)
    st = dict(
        u=u0.tolist(), loss=float(loss), grad=np.asarray(g, float).tolist(), lr=float(opts["lr"]), terms=floats(t)
    )
    ok = finite(loss, g)
    return st, Eval(ok, not ok, st["loss"], st["terms"], len(obj.names), 1, f"lr {st['lr']:.3g}")


def step(obj, st, opts):
    st = dict(st)
    u, g = jnp.asarray(st["u"]), jnp.asarray(st["grad"])
    cand = jnp.clip(u - st["lr"] * g / (jnp.linalg.norm(g) + 1e-12), opts["lo"], opts["hi"])
    loss, cg, t = obj.value_and_grad(opts["grad"])(cand)
    loss = float(loss)
    ok = bool(np.isfinite(loss) and loss < st["loss"])
    info = f"candidate loss {loss:.6g}, |grad| {float(jnp.linalg.norm(g)):.3g}"
    if ok:
        st.update(u=np.asarray(cand).tolist(), loss=loss, grad=np.asarray(cg, float).tolist(), terms=floats(t))
    else:
        st["lr"] /= 2
    return st, Eval(
        ok,
        not ok,
        st["loss"],
        st["terms"] if ok else {},
        len(obj.names),
        1,
        info + ("" if ok else f" REJECTED, lr -> {st['lr']:.3g}"),
    )
