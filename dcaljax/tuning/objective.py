"""The tuning loss: closed-loop tracking error over training scenarios, differentiated end to end.

For log-gain parameters u (see `parameterization`) and training scenarios i = 1..S,

    loss(u) = R_i [ l_i ],   l_i = m_i + w_tau P_i + w_tv C_i

    R        the risk over the scenarios (`risk`: mean, CVaR_alpha of the worst alpha fraction, max,
             or a smooth one: soft CVaR, entropic)

    m_i  RMSE_Tc = 1e3 sqrt(se_cart / n) (mm, eq. 15), or RMSE_J (deg, eq. 16), or MSE (mm^2)
    P_i  = over2 / (tau_lim^2 n dt): mean square of the torque above the joint-side limit,
           as a fraction of the limit (dimensionless; 0 when within the limit)
    C_i  = tv / (tau_lim n): mean |tau_k - tau_k-1| per step as a fraction of the limit (chattering)

each from the Summary of one vmapped record=False rollout with a fixed (training) noise key:
common random numbers. A diverged rollout makes its m_i NaN, so the loss is NaN whatever the
risk and the optimiser rejects the step. With tau_cap (the torque constraint) the loss is +inf
wherever the peak motor torque of any training scenario exceeds tau_cap: an extreme barrier, the
feasible set's indicator, which no short spike can beat (the peak itself is tested, not a mean
square); the smooth penalty P_i, from (1 - tau_margin) x the limit, steers the gradient and the
Gauss-Newton model away from the boundary before the barrier is met. With tau_res instead, the
limit is least squares: loss += w_c sum_i sum_j c_ij^2, c_ij = max(0, peak_ij - 0.98 cap) / cap
for every scenario i and joint j (outside the risk), finite on both sides of the cap, so the
Gauss-Newton model sees the limit coming. Gradients: forward mode (jax.jacfwd, one tangent per
log-gain, the DiffTune approach) or reverse mode (jax.grad through the scan).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.sim.metrics import summary_rmse
from dcaljax.sim.scenarios import Scenario, stack
from dcaljax.model.trajectory import Task, default_horizon

from . import risk as _risk
from .parameterization import GainSpace, from_params

METRICS = ("rmse_tc", "rmse_j", "mse")
GRAD_MODES = ("forward", "reverse")
W_TAU = 1e3  # mm (or the metric's unit) per unit of mean-square fractional overshoot
TIME_FIELDS = ("t", "X", "Xd", "Xdd", "q", "qd", "qdd", "payload", "obj", "mask")
TAU_RES_MARGIN = 0.02  # the torque residuals start at 0.98 x the cap
_EVAL_SALT = 1_000_003  # evaluation keys are drawn from a different stream than training keys


def truncate_task(task: Task, n_steps: int) -> Task:
    """The first n_steps samples of a (possibly stacked) task: time arrays sliced, the rest kept."""
    axis = task.t.ndim - 1
    if not 0 < n_steps <= task.t.shape[axis]:
        raise ValueError(f"n_steps must be in 1..{task.t.shape[axis]}, got {n_steps}")
    sl = lambda a: jax.lax.slice_in_dim(a, 0, n_steps, axis=axis)
    return task._replace(
        **{f: sl(getattr(task, f)) for f in TIME_FIELDS}, duration=jnp.minimum(task.duration, n_steps * task.dt)
    )


def build_tasks(robot, scs: Scenario, n_steps: int | None = None) -> Task:
    """Stacked P&T tasks of stacked scenarios on the default horizon, truncated to n_steps."""
    n = default_horizon()
    tasks = jax.vmap(lambda a: dj.pick_and_throw(a, robot, n_steps=n))(scs.a_max)
    return tasks if n_steps is None or n_steps == n else truncate_task(tasks, n_steps)


def training_keys(seed: int, n: int):
    """Fixed noise keys of the training rollouts (one per scenario)."""
    return jax.random.split(jax.random.key(seed), n)


def eval_keys(seed: int, n_seeds: int, n: int):
    """Held-out noise keys (n_seeds, n), disjoint stream from `training_keys`."""
    k = jax.random.fold_in(jax.random.key(seed), _EVAL_SALT)
    return jax.random.split(k, n_seeds * n).reshape(n_seeds, n)


class _Cfg(NamedTuple):
    """Static (hashable) part of a loss: jitted functions are cached on it, so Objectives with
    the same configuration share compilations."""

    space: GainSpace
    metric: str
    w_tau: float
    w_tv: float
    exact_sign: bool
    alpha: float = 1.0  # risk: 1 mean, 0 max, else CVaR_alpha (`risk.parse`)
    tau_cap: float | None = None  # motor-side torque constraint (N m) on every scenario, None: off
    smooth: tuple | None = None  # a smooth risk (`risk.smooth`) in place of alpha's, None: off
    tau_res: tuple | None = None  # the torque limit as residuals: (weight w_c, motor-side cap), None: off


def _summaries(cfg: _Cfg, data, gains, keys, **sim_kw):
    robot, scs, tasks = data
    run = lambda sc, k, t: (
        dj.simulate(
            robot,
            cfg.space.controller,
            gains,
            sc,
            k,
            t,
            record=False,
            exact_sign=cfg.exact_sign,
            schedule=cfg.space.schedule,
            **sim_kw,
        ).summary
    )
    return jax.vmap(run)(scs, keys, tasks)


def _terms(cfg: _Cfg, data, s):
    robot, _, tasks = data
    lim = robot.tau_limit
    T = s.n * tasks.dt
    bad = s.diverged | ~jnp.isfinite(s.se_cart)
    nan = lambda v: jnp.where(bad, jnp.nan, v)
    rmse_tc, rmse_j = (nan(v) for v in summary_rmse(s))
    mse = nan(1e6 * s.se_cart / s.n)
    metric = {"rmse_tc": rmse_tc, "rmse_j": rmse_j, "mse": mse}[cfg.metric]
    pen_tau = s.over2 / (lim**2 * T)
    pen_tv = s.tv / (lim * s.n)
    total = metric + cfg.w_tau * pen_tau + cfg.w_tv * pen_tv
    con = {} if cfg.tau_res is None else {"con": jnp.sum(_over_cap(cfg, s.tau_peak / robot.gear_ratio) ** 2, -1)}
    return con | {
        "total": total,
        "rmse_tc": rmse_tc,
        "rmse_j": rmse_j,
        "pen_tau": pen_tau,
        "pen_tv": pen_tv,
        "peak_motor": nan(jnp.max(s.tau_peak, -1) / robot.gear_ratio),
        "diverged": bad,
    }


def _over_cap(cfg: _Cfg, peak):
    """The torque residuals c_j = max(0, peak_j - (1 - TAU_RES_MARGIN) cap) / cap of motor-side
    peaks (..., 4): zero until the peak nears the cap, then growing, so that w_c |c|^2 holds the
    peak inside the cap with a finite loss on both sides of it (no barrier)."""
    cap = cfg.tau_res[1]
    return jnp.maximum(peak - (1 - TAU_RES_MARGIN) * cap, 0.0) / cap


def _aggregate(cfg: _Cfg, t):
    """The risk of the per-scenario totals; +inf where the torque constraint is violated."""
    if cfg.smooth is None:
        loss = _risk.aggregate(t["total"], cfg.alpha)
    else:
        loss = _risk.smooth_aggregate(t["total"], cfg.smooth)
    if cfg.tau_res is not None:  # every scenario, whatever its rank
        loss = loss + cfg.tau_res[0] * jnp.sum(t["con"])
    if cfg.tau_cap is None:
        return loss
    over = jnp.any(jnp.where(t["diverged"], False, t["peak_motor"] > cfg.tau_cap))
    return jnp.where(over & jnp.isfinite(loss), jnp.inf, loss)


def _loss(cfg: _Cfg, data, keys, u, sim_kw=()):
    t = _terms(cfg, data, _summaries(cfg, data, from_params(cfg.space, u), keys, **dict(sim_kw)))
    return _aggregate(cfg, t), t


_loss_jit = jax.jit(_loss, static_argnums=(0, 4))
_batch_jit = jax.jit(lambda cfg, data, keys, U: jax.vmap(lambda u: _loss(cfg, data, keys, u)[0])(U), static_argnums=0)


@partial(jax.jit, static_argnums=(0, 4, 5))
def _value_and_grad(cfg: _Cfg, data, keys, u, mode, sim_kw):
    f = lambda v: (lambda lt: (lt[0], lt))(_loss(cfg, data, keys, v, sim_kw))
    if mode == "forward":  # one tangent per log-gain
        g, (loss, t) = jax.jacfwd(f, has_aux=True)(u)
    else:
        g, (loss, t) = jax.grad(f, has_aux=True)(u)
    return loss, g, t


def _residuals(cfg: _Cfg, data, keys, u):
    """Per-scenario residual vectors of the loss from recorded rollouts, and their Summaries:
    rho (S, 3N) with |rho_i| = the metric's root (RMSE_Tc in mm, RMSE_J in deg), pi (S, 4N) with
    |pi_i|^2 = P_i, d (S, 4(N-1)) with sum |d_i| = C_i (the chattering penalty is an L1 sum), and
    with `cfg.tau_res` the torque residuals c (S, 4) of the peaks (`_over_cap`)."""
    robot, scs, tasks = data
    gains = from_params(cfg.space, u)
    lim = robot.tau_limit

    def one(sc, k, t):
        o = dj.simulate(
            robot, cfg.space.controller, gains, sc, k, t, exact_sign=cfg.exact_sign, schedule=cfg.space.schedule
        )
        s, m = o.summary, o.mask[:, None]
        e = jnp.rad2deg(o.q - o.q_d) if cfg.metric == "rmse_j" else 1e3 * (o.X[:, :3] - o.X_d[:, :3])
        rho = (e * m / jnp.sqrt(s.n)).ravel()
        pi = (jnp.maximum(jnp.abs(o.tau) - lim, 0.0) * m / (lim * jnp.sqrt(s.n))).ravel()
        d = (jnp.diff(o.tau, axis=0) * m[1:] / (lim * s.n)).ravel()
        if cfg.tau_res is None:
            return (rho, pi, d), s
        c = _over_cap(cfg, jnp.max(jnp.abs(o.tau) * m, axis=0) / robot.gear_ratio)  # tau_peak's max
        return (rho, pi, d, c), s

    return jax.vmap(one)(scs, keys, tasks)


@partial(jax.jit, static_argnums=0)
def _gauss_newton(cfg: _Cfg, data, keys, u):
    """(loss, gradient, Gauss-Newton matrix, terms) at u, from the forward-mode Jacobian of the
    residuals (`_residuals`; the risk's part `_risk_model`). With the torque limit as residuals c
    (`cfg.tau_res`), w_c sum_i |c_i|^2 over every scenario by Gauss-Newton (2 w_c J^T J)."""
    res, s = _residuals(cfg, data, keys, u)
    J = jax.jacfwd(lambda v: _residuals(cfg, data, keys, v)[0])(u)
    t = _terms(cfg, data, s)
    g, H = _risk_model(cfg, t, res[:3], J[:3])
    if cfg.tau_res is not None:
        w_c, Jc = cfg.tau_res[0], J[3]
        g = g + 2 * w_c * jnp.einsum("sjn,sj->n", Jc, res[3])
        H = H + 2 * w_c * jnp.einsum("sjn,sjm->nm", Jc, Jc)
    return _aggregate(cfg, t), g, H, t


def _risk_model(cfg: _Cfg, t, res, J):
    """(gradient, matrix) of the risk of the per-scenario losses. Per scenario: metric m = |rho|
    (rmse_*) or |rho|^2 (mse), P = |pi|^2, C = sum |d|. The gradient is exact. The matrix majorises
    the loss to second order: m = |rho| by the tangent bound |rho| <= (|rho|^2 + m0^2) / (2 m0)
    (curvature J^T J / m0), P by Gauss-Newton (2 J^T J), C = sum |d| by the same bound per
    element, |d| floored at the mean |d| so that the smallest torque increments do not lock the step."""
    (rho, pi, d), (Jr, Jp, Jd) = res, J
    m = jnp.linalg.norm(rho, axis=1)
    if cfg.metric == "mse":
        wr, gr = 2.0 * jnp.ones_like(m), 2.0 * rho
    else:
        wr, gr = 1.0 / m, rho / m[:, None]
    ad = jnp.maximum(jnp.abs(d), jnp.mean(jnp.abs(d), axis=1, keepdims=True))
    ein = jnp.einsum
    if cfg.smooth is not None:
        g, H = _smooth_model(cfg, t["total"], (Jr, Jp, Jd), (gr, pi, jnp.sign(d)), (wr, 1.0 / ad))
        return g, H
    if cfg.alpha >= 1:  # the mean: 1/S on every scenario (the arithmetic of the original mean loss)
        g = (
            ein("skn,sk->n", Jr, gr)
            + 2 * cfg.w_tau * ein("skn,sk->n", Jp, pi)
            + cfg.w_tv * ein("skn,sk->n", Jd, jnp.sign(d))
        ) / m.size
        H = (
            ein("skn,skm,s->nm", Jr, Jr, wr)
            + 2 * cfg.w_tau * ein("skn,skm->nm", Jp, Jp)
            + cfg.w_tv * ein("skn,skm,sk->nm", Jd, Jd, 1.0 / ad)
        ) / m.size
        return g, H
    w = _risk.weights(t["total"], cfg.alpha)  # per-scenario weights of the risk, held fixed
    g = (
        ein("skn,sk,s->n", Jr, gr, w)
        + 2 * cfg.w_tau * ein("skn,sk,s->n", Jp, pi, w)
        + cfg.w_tv * ein("skn,sk,s->n", Jd, jnp.sign(d), w)
    )
    H = (
        ein("skn,skm,s->nm", Jr, Jr, wr * w)
        + 2 * cfg.w_tau * ein("skn,skm,s->nm", Jp, Jp, w)
        + cfg.w_tv * ein("skn,skm,sk,s->nm", Jd, Jd, 1.0 / ad, w)
    )
    return g, H


def _smooth_model(cfg: _Cfg, total, J, r, c):
    """(gradient, matrix) of a smooth risk R(l) over the scenarios' models (`_gauss_newton`):
    G_s = dl_s/du and H_s per scenario, g = G^T w, H = sum_s w_s H_s + G^T (d2R/dl2) G with
    w = dR/dl at the current l (exact, not a ranking held fixed). Non-finite l: the loss is NaN."""
    (Jr, Jp, Jd), (gr, pi, sd), (wr, iad) = J, r, c
    ein = jnp.einsum
    G = ein("skn,sk->sn", Jr, gr) + 2 * cfg.w_tau * ein("skn,sk->sn", Jp, pi) + cfg.w_tv * ein("skn,sk->sn", Jd, sd)
    Hs = (
        ein("skn,skm,s->snm", Jr, Jr, wr)
        + 2 * cfg.w_tau * ein("skn,skm->snm", Jp, Jp)
        + cfg.w_tv * ein("skn,skm,sk->snm", Jd, Jd, iad)
    )
    v = jnp.where(jnp.isfinite(total), total, 0.0)
    w, C = _risk.smooth_weights(v, cfg.smooth), _risk.smooth_curvature(v, cfg.smooth)
    return G.T @ w, ein("s,snm->nm", w, Hs) + G.T @ C @ G


@partial(jax.jit, static_argnums=0)
def _evaluate(cfg: _Cfg, data, gains, keys):
    robot, scs, tasks = data

    def one(ks):
        run = lambda sc, k, t: dj.simulate(
            robot,
            cfg.space.controller,
            gains,
            sc,
            k,
            t,
            record=False,
            exact_sign=cfg.exact_sign,
            schedule=cfg.space.schedule,
        )

        def metrics(sc, k, t):
            out = run(sc, k, t)
            return {
                "rmse_tc": dj.rmse_cartesian(out),
                "rmse_j": dj.rmse_joint(out),
                "peak_motor": dj.peak_torque(out),
                "landing": dj.landing_error(out),
                "saturation": dj.saturation_fraction(out),
                "diverged": out.diverged,
                "chatter": out.summary.tv / (out.summary.n * out.gear_ratio),
            }

        return jax.vmap(metrics)(scs, ks, tasks)

    return jax.lax.map(one, keys)


class Objective:
    """loss(u) over stacked training scenarios; jitted value, value-and-gradient and evaluation.

    space: the GainSpace; scenarios: names ("S1", "S2") or Scenario objects; n_steps: truncate
    the task (tests, short benchmarks); seed: training keys; metric: one of METRICS.
    tau_margin: penalise torque above (1 - tau_margin) times the limit (a safety margin; the
    reported peak torques and `evaluate` always use the true limit).
    risk: 'mean', 'cvar:ALPHA', 'max', 'softcvar:ALPHA:TAU' or 'entropic:THETA' over the
    scenarios (`risk.parse`, `risk.smooth`). torque_residual: w_c > 0 puts the torque limit in the
    least squares instead (w_c sum over every scenario and joint of c^2, `_over_cap`), in place of
    the +inf of constrain_torque. constrain_torque: the
    peak motor torque of every scenario must stay within the robot's limit (loss +inf outside).
    """

    def __init__(
        self,
        space: GainSpace,
        scenarios: Sequence = ("S1", "S2"),
        *,
        robot=None,
        n_steps=None,
        seed: int = 0,
        metric: str = "rmse_tc",
        w_tau: float = W_TAU,
        w_tv: float = 0.0,
        exact_sign: bool = False,
        keys=None,
        tau_margin: float = 0.0,
        names: Sequence | None = None,
        risk: str = "mean",
        constrain_torque: bool = False,
        torque_residual: float = 0.0,
    ):
        if metric not in METRICS:
            raise ValueError(f"unknown metric {metric!r}; choose one of {', '.join(METRICS)}")
        for name, w in (("w_tau", w_tau), ("w_tv", w_tv), ("torque_residual", torque_residual)):
            if not (np.isfinite(w) and w >= 0):
                raise ValueError(f"{name} must be finite and non-negative, got {w!r}")
        if not (np.isfinite(tau_margin) and 0 <= tau_margin < 1):
            raise ValueError(f"tau_margin must be in [0, 1), got {tau_margin!r}")
        if not len(scenarios):
            raise ValueError("no training scenario given")
        self.space, self.metric, self.w_tau, self.w_tv, self.exact_sign = space, metric, w_tau, w_tv, exact_sign
        self.robot = robot or dj.T3KR()
        self.tau_margin = tau_margin
        self.names = (
            tuple(names)
            if names is not None
            else tuple(s if isinstance(s, str) else f"scenario{i}" for i, s in enumerate(scenarios))
        )
        self.scs = stack([dj.scenario(s) if isinstance(s, str) else s for s in scenarios])
        self.tasks = build_tasks(self.robot, self.scs, n_steps)
        self.n_steps = int(self.tasks.t.shape[-1])
        self.keys = training_keys(seed, len(self.names)) if keys is None else keys
        self.lim = float(self.robot.tau_limit)
        self.alpha, sm = _risk.parse(risk), _risk.smooth(risk)
        self.risk = _risk.label(self.alpha, sm)
        cap = float(self.robot.tau_max)
        self.tau_cap = cap if constrain_torque and not torque_residual else None
        res = (float(torque_residual), cap) if torque_residual else None
        self.cfg = _Cfg(space, metric, float(w_tau), float(w_tv), bool(exact_sign), self.alpha, self.tau_cap, sm, res)
        train_robot = self.robot.replace(tau_max=self.robot.tau_max * (1 - tau_margin)) if tau_margin else self.robot
        # Scenarios (and their keys) sharded over the host devices: S rollouts on S cores.
        S = len(self.names)
        scs, tasks = dj.shard_batch((self.scs, self.tasks), S)
        self.keys = dj.shard_batch(self.keys, S)
        self.data = (train_robot, scs, tasks)
        self.eval_data = (self.robot, scs, tasks)

    # -- the loss -------------------------------------------------------------------------
    def loss(self, u):
        """(loss, per-scenario terms) at u (n,), jitted."""
        return _loss_jit(self.cfg, self.data, self.keys, jnp.asarray(u))

    def summaries(self, gains, keys, **sim_kw):
        """Summary of each training scenario (vmapped, record=False) for `gains`."""
        return _summaries(self.cfg, self.data, gains, keys, **sim_kw)

    def terms(self, s):
        """Per-scenario terms (S,) of the loss from stacked Summaries."""
        return _terms(self.cfg, self.data, s)

    def value_and_grad(self, mode: str = "forward", checkpoint: bool = True):
        """Jitted u -> (loss, grad (n,), terms). mode "forward": jacfwd over the n log-gains;
        "reverse": jax.grad, through simulate(checkpoint=checkpoint)."""
        if mode not in GRAD_MODES:
            raise ValueError(f"unknown grad mode {mode!r}; choose one of {', '.join(GRAD_MODES)}")
        kw = (("checkpoint", True),) if mode == "reverse" and checkpoint else ()
        return lambda u: _value_and_grad(self.cfg, self.data, self.keys, jnp.asarray(u), mode, kw)

    def gauss_newton(self, u):
        """(loss, gradient (n,), Gauss-Newton matrix (n, n), terms) at u, jitted (`_gauss_newton`):
        one forward-mode pass with n tangents through recorded rollouts."""
        return _gauss_newton(self.cfg, self.data, self.keys, jnp.asarray(u))

    def batch_loss(self, U):
        """Loss of each row of U (P, n), one vmapped batch of P x S rollouts (for CMA-ES, random search)."""
        return _batch_jit(self.cfg, self.data, self.keys, jnp.asarray(U))

    # -- held-out evaluation --------------------------------------------------------------
    def evaluate(self, gains: dict, keys) -> dict:
        """Metrics on held-out keys (E, S): rmse_tc (E, S) mm, rmse_j (E, S) deg, peak_motor
        (E, S, 4) N m motor side, landing (E, S, 8) mm, saturation (E, S), diverged (E, S), chatter
        (E, S) mean |tau_k - tau_k-1| per step, motor side (N m)."""
        g = {k: jnp.asarray(v, float) for k, v in gains.items()}
        return jax.tree_util.tree_map(np.asarray, _evaluate(self.cfg, self.eval_data, g, keys))
