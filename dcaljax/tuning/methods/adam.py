"""Adam on log-gains with gradients clipped to a global norm (forward- or reverse-mode gradients).

A step proposes u' = u - lr adam(clip(grad)); a non-finite loss or gradient at u', or a loss
above `blowup` times the current one, refuses it (u and the optimiser state kept) and
multiplies lr by `lr_cut`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .base import Eval, finite, floats

DEFAULTS = dict(lr=0.3, clip=1.0, b2=0.99, grad="forward", lr_cut=0.5, blowup=10.0)


def _tx(opts):
    return optax.chain(optax.clip_by_global_norm(opts["clip"]), optax.scale_by_adam(b2=opts["b2"]))


def _leaves(tree):
    return [np.asarray(v).tolist() for v in jax.tree_util.tree_leaves(tree)]


def _unleaves(template, leaves):
    tl, tdef = jax.tree_util.tree_flatten(template)
    if len(tl) != len(leaves):
        raise ValueError("checkpoint optimiser state does not match the optimiser")
    return jax.tree_util.tree_unflatten(
        tdef, [jnp.asarray(np.asarray(v, np.asarray(t).dtype)) for t, v in zip(tl, leaves)]
    )


def _vg(obj, opts):
    return obj.value_and_grad(opts["grad"])


def init(obj, u0, opts):
    u0 = np.asarray(u0, np.float64)
    loss, g, t = _vg(obj, opts)(u0)
    loss = float(loss)
    st = dict(
        u=u0.tolist(),
        loss=loss,
        grad=np.asarray(g, float).tolist(),
        opt_state=_leaves(_tx(opts).init(u0)),
        lr=float(opts["lr"]),
        terms=floats(t),
    )
    return st, Eval(finite(loss, g), not finite(loss, g), loss, st["terms"], len(obj.names), 1, f"lr {st['lr']:.3g}")


def step(obj, st, opts):
    tx = _tx(opts)
    u = jnp.asarray(st["u"], jnp.float64)
    opt = _unleaves(tx.init(u), st["opt_state"])
    upd, opt_new = tx.update(jnp.asarray(st["grad"], jnp.float64), opt, u)
    u_new = u - st["lr"] * upd
    loss, g, t = _vg(obj, opts)(u_new)
    loss, g = float(loss), np.asarray(g, float)
    ok = finite(loss, g, u_new) and loss <= opts["blowup"] * st["loss"]
    st = dict(st)
    if ok:
        st.update(u=np.asarray(u_new).tolist(), loss=loss, grad=g.tolist(), opt_state=_leaves(opt_new), terms=floats(t))
        info = f"|g| {np.linalg.norm(g):.3g} | lr {st['lr']:.3g}"
    else:
        st["lr"] *= opts["lr_cut"]
        why = "non-finite loss/gradient" if not finite(loss, g) else f"loss {loss:.3g} > {opts['blowup']:g} x current"
        info = f"REJECTED ({why}), lr -> {st['lr']:.3g}"
    return st, Eval(ok, not ok, st["loss"], st["terms"] if ok else {}, len(obj.names), 1, info)
