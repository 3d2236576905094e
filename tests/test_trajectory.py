"""Pick-and-throw reference (paper Section 4.1, Fig. 2; DESIGN §5): jerk-limited S-curves against
closed forms, the sampled task against an independent numpy rebuild, its derivatives, the throws'
ballistics, the payload schedule, vmap over a_max, bad input and the Fig. 2 plot."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.model import trajectory as tr

G = 9.81
S1, S2 = 4.2 * G, 9.0 * G
GEO = tr.default_geometry()
scurve = jax.jit(dj.scurve)  # one compilation per input shape instead of eager dispatch
S_R = np.linalg.norm(GEO.releases - GEO.picks, axis=1)  # pick -> release distance of each throw


# ------------------------------------------------------------- independent numpy S-curve


def _accel(vp, a, j):
    """Rest -> vp under |acc| <= a, |jerk| <= j: (jerk time Tj, constant-acc time Tc, distance)."""
    Tj = min(a / j, np.sqrt(vp / j))
    Tc = vp / (j * Tj) - Tj if vp > 0 else 0.0
    return Tj, Tc, vp * (2 * Tj + Tc) / 2  # the ramp is point-symmetric: mean speed vp / 2


def _profile(D, v, a, j):
    """Phase durations (7,) and jerks (7,) of the rest-to-rest S-curve, peak speed by bisection."""
    if D <= 0:
        return np.zeros(7), np.zeros(7)
    vp = v
    if 2 * _accel(v, a, j)[2] > D:
        lo, hi = 0.0, v
        for _ in range(200):
            vp = (lo + hi) / 2
            lo, hi = (vp, hi) if 2 * _accel(vp, a, j)[2] < D else (lo, vp)
    Tj, Tc, d = _accel(vp, a, j)
    return np.array([Tj, Tc, Tj, (D - 2 * d) / vp, Tj, Tc, Tj]), j * np.array([1, 0, -1, 0, -1, 0, 1.0])


def _eval(dur, jerk, tau):
    """(s, v, a) of a profile at local times tau, integrating each constant-jerk phase."""
    tau = np.asarray(tau, float)
    out = np.zeros((3,) + tau.shape)
    s = v = acc = t0 = 0.0
    for T, jk in zip(dur, jerk):
        x = tau - t0
        m = x >= 0  # later phases overwrite
        out[:, m] = [
            s + v * x[m] + acc * x[m] ** 2 / 2 + jk * x[m] ** 3 / 6,
            v + acc * x[m] + jk * x[m] ** 2 / 2,
            acc + jk * x[m],
        ]
        s, v, acc, t0 = s + v * T + acc * T**2 / 2 + jk * T**3 / 6, v + acc * T + jk * T**2 / 2, acc + jk * T, t0 + T
    out[:, tau > t0] = np.array([s, v, acc])[:, None]
    return out


def _segments(geo=GEO):
    """The task of Section 4.1: rest at P0; per object, move to P_i, grip, throw to the stop; back to P0.
    Each entry: (start (3,), end (3,), speed limit, or None for a rest of T_DWELL)."""
    segs, prev = [(geo.P0, geo.P0, None)], geo.P0
    for i in range(8):
        segs += [
            (prev, geo.picks[i], tr.V_MOVE),
            (geo.picks[i], geo.picks[i], None),
            (geo.picks[i], geo.stops[i], geo.v_release[i]),
        ]
        prev = geo.stops[i]
    return segs + [(prev, geo.P0, tr.V_MOVE)]


def _reference(a_max, t):
    """Independent rebuild of the continuous reference: (P, V, A) (3, n, 3) at times t, phase
    boundary times (jerk discontinuities) and segment start times."""
    j = a_max / tr.T_JERK
    P, V, A = np.zeros((3, len(t), 3))
    P[:] = GEO.P0
    t0, kinks, starts = 0.0, [], []
    for S, E, vl in _segments():
        D = np.linalg.norm(E - S)
        dur, jerk = (np.full(7, tr.T_DWELL / 7), np.zeros(7)) if vl is None else _profile(D, vl, a_max, j)
        u = (E - S) / D if D > 0 else np.zeros(3)
        m = (t >= t0) & (t < t0 + dur.sum())
        s, v, a = _eval(dur, jerk, t[m] - t0)
        P[m], V[m], A[m] = S + s[:, None] * u, v[:, None] * u, a[:, None] * u
        starts.append(t0)
        kinks += list(t0 + np.cumsum(dur))
        t0 += dur.sum()
    return P, V, A, np.array(kinks), np.array(starts), t0


@pytest.fixture(scope="module")
def tasks(robot):
    return {"S1": dj.pick_and_throw(S1, robot), "S2": dj.pick_and_throw(S2, robot)}


def _release_state(task, i):
    """Reference (P, V) at the exact release time t_ri, from the first sample after it by a
    Taylor step back (exact to jerk dt^3 / 6 < 1e-7 m)."""
    k = int(task.release_index[i])
    d = float(task.t[k] - task.release_times[i])
    X, Xd, Xdd = (np.asarray(x[k, :3]) for x in (task.X, task.Xd, task.Xdd))
    return X - Xd * d + Xdd * d**2 / 2, Xd - Xdd * d


# ---------------------------------------------------------------------- S-curve cases

D_, V_, A_, J_ = 1.0, 2.0, 20.0, 400.0  # a_max^2 / j_max = 1 m/s: v_max = 2 reaches a_max, 0.5 does not


def _closed_form_cases():
    """(D, v_max, peak speed, peak acc, durations (7,)) of the four cases, derived by hand."""
    cases = []
    # cruise, a_max reached: ramps of a/j, constant acc (v - a^2/j)/a, cruise covers the rest.
    Tj, Tc = A_ / J_, V_ / A_ - A_ / J_
    cases.append((D_, V_, V_, A_, [Tj, Tc, Tj, (D_ - V_ * (2 * Tj + Tc)) / V_, Tj, Tc, Tj]))
    # cruise, a_max not reached (v = 0.5 < a^2/j): v = j Tj^2, peak acc j Tj.
    v = 0.5
    Tj = np.sqrt(v / J_)
    cases.append((D_, v, v, J_ * Tj, [Tj, 0, Tj, (D_ - 2 * v * Tj) / v, Tj, 0, Tj]))
    # no cruise, a_max reached: D = v (v/a + a/j) -> v^2 + (a^2/j) v - a D = 0.
    D = 0.2
    v = (-(A_**2) / J_ + np.sqrt((A_**2 / J_) ** 2 + 4 * A_ * D)) / 2
    cases.append((D, V_, v, A_, [A_ / J_, v / A_ - A_ / J_, A_ / J_, 0, A_ / J_, v / A_ - A_ / J_, A_ / J_]))
    # no cruise, a_max not reached: D = 2 v Tj = 2 j Tj^3.
    D = 0.01
    Tj = (D / (2 * J_)) ** (1 / 3)
    cases.append((D, V_, J_ * Tj**2, J_ * Tj, [Tj, 0, Tj, 0, Tj, 0, Tj]))
    return cases


N_EVAL = 20001  # fixed sample count: one compilation of the jitted evaluator below


@jax.jit
def _scurve_eval_jit(dur, jerk, t):
    return jnp.stack(dj.scurve_eval(tr.SCurve(*(jnp.broadcast_to(x, t.shape + (7,)) for x in (dur, jerk))), t))


def _eval_lib(c, t):
    """dj.scurve_eval of profile c at times t (n <= N_EVAL,): array (4, n) of s, v, a, jerk."""
    t = np.asarray(t, float)
    return np.asarray(_scurve_eval_jit(c.durations, c.jerks, np.pad(t, (0, N_EVAL - len(t)))))[:, : len(t)]


@pytest.mark.parametrize("case", range(4), ids=["cruise_amax", "cruise_no_amax", "nocruise_amax", "nocruise_no_amax"])
def test_scurve_cases_match_closed_forms(case):
    """Durations of dj.scurve equal the hand-derived ones; the profile ends at rest at D; the peak
    speed/acc are the expected ones and no limit is exceeded; jerk takes only 0, +-j_max."""
    D, v_max, v_peak, a_peak, dur = _closed_form_cases()[case]
    c = scurve(D, v_max, A_, J_)
    np.testing.assert_allclose(c.durations, dur, rtol=1e-12, atol=1e-14)
    assert (np.asarray(c.durations)[[1, 5]] > 1e-3).tolist() == [case in (0, 2)] * 2  # a_max reached
    assert (float(c.durations[3]) > 1e-3) == (case < 2)  # cruise
    T = float(c.T)
    s, v, a, jk = _eval_lib(c, np.linspace(0, T, N_EVAL))
    np.testing.assert_allclose([s[-1], v[-1], a[-1]], [D, 0, 0], atol=1e-12)
    np.testing.assert_allclose([s[0], v[0], a[0]], [0, 0, 0], atol=0)
    assert np.all(np.diff(s) >= -1e-15) and v.max() <= v_max * (1 + 1e-12) and np.abs(a).max() <= A_ * (1 + 1e-12)
    _, v_ends, a_ends, _ = _eval_lib(c, np.cumsum(np.asarray(c.durations)))
    np.testing.assert_allclose(
        [a_ends[0], a_ends[1], v_ends[2], v_ends[3]], [a_peak, a_peak, v_peak, v_peak], rtol=1e-12
    )  # peak acc over phases 1-2, peak speed over phase 4
    assert set(np.round(np.unique(jk) / J_, 12)) <= {-1.0, 0.0, 1.0}
    # Independent bisection rebuild gives the same profile.
    ref = _eval(*_profile(D, v_max, A_, J_), np.linspace(0, T, N_EVAL))
    np.testing.assert_allclose(np.array([s, v, a]), ref, rtol=0, atol=1e-9)


def test_scurve_batched_degenerate_and_continuous_in_its_inputs():
    """Vectorised over the four cases at once; D = 0 gives a zero-length profile; crossing a case
    boundary (cruise / no cruise, a_max reached / not) changes the durations continuously."""
    cases = _closed_form_cases()
    c = scurve(np.array([x[0] for x in cases]), np.array([x[1] for x in cases]), A_, J_)
    np.testing.assert_allclose(c.durations, [x[4] for x in cases], rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(scurve(0.0, V_, A_, J_).durations, np.zeros(7))
    vb = A_**2 / J_
    for D, v in [
        (V_ * (V_ / A_ + A_ / J_), V_),  # cruise just starts, a_max reached
        (2 * vb * np.sqrt(vb / J_), vb),  # cruise just starts at v = a^2 / j
        (D_, vb),
    ]:  # a_max just reached, cruise
        lo, hi = (scurve(D * (1 + e), v * (1 + f), A_, J_).durations for e, f in [(-1e-10, 0), (1e-10, 0)])
        np.testing.assert_allclose(lo, hi, atol=1e-8)
        lo, hi = (scurve(D, v * (1 + f), A_, J_).durations for f in (-1e-10, 1e-10))
        np.testing.assert_allclose(lo, hi, atol=1e-8)


def _state_just_before_after(c, S, u, times, eps):
    s, v, a, _ = _eval_lib(c, np.concatenate([times - eps, times + eps]))
    n = len(times)
    cart = np.stack([S + s[:, None] * u, v[:, None] * u, a[:, None] * u])  # (3, 2n, 3)
    return cart[:, :n], cart[:, n:]


@pytest.mark.parametrize("a_max", [S1, S2], ids=["S1", "S2"])
def test_continuity_at_every_phase_and_segment_boundary(a_max):
    """Position, velocity, acceleration of dj.scurve_eval continuous at each of the 7 phase
    boundaries of every segment of the task and across consecutive segments (eps = 1e-9 s either
    side: jumps bounded by the next derivative's limit times 2 eps)."""
    eps, j = 1e-9, a_max / tr.T_JERK
    tol = 2 * eps * np.array([max(tr.V_MOVE, GEO.v_release.max()), a_max, j]) * (1 + 1e-6) + 1e-12
    prev_end = None
    for S, E, vl in _segments():
        D = np.linalg.norm(E - S)
        c = scurve(D, 1.0 if vl is None else vl, a_max, j)
        u = (E - S) / D if D > 0 else np.zeros(3)
        ends = np.cumsum(np.asarray(c.durations))
        before, after = _state_just_before_after(c, S, u, ends[:-1], eps)
        assert np.all(np.max(np.abs(after - before), axis=(1, 2)) <= tol)
        at = _state_just_before_after(c, S, u, np.array([0.0, float(c.T)]), 0.0)[0]  # (P, V, A) at 0, T
        np.testing.assert_allclose(at[:, 1], [E, np.zeros(3), np.zeros(3)], atol=1e-12)  # ends at rest at E
        np.testing.assert_allclose(at[:, 0], [S, np.zeros(3), np.zeros(3)], atol=1e-15)
        if prev_end is not None:
            np.testing.assert_allclose(at[:, 0], prev_end, atol=1e-12)  # segments chain
        prev_end = at[:, 1]
    np.testing.assert_allclose(prev_end[0], GEO.P0, atol=1e-12)


# ------------------------------------------------------------------------- sampled task


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S1", "S2"])
def test_task_equals_independent_rebuild_and_respects_limits(tasks, name):
    """X, Xd, Xdd equal the numpy rebuild of Section 4.1 at every sample (1e-9); |acc| <= a_max and
    |jerk| <= j_max = a_max / T_JERK, both reached (1e-9 relative); speed <= the move/throw limits."""
    task, a_max = tasks[name], {"S1": S1, "S2": S2}[name]
    j = a_max / tr.T_JERK
    t = np.asarray(task.t)
    P, V, A, _, _, T = _reference(a_max, t)
    np.testing.assert_allclose(float(task.duration), T, rtol=1e-12)
    np.testing.assert_array_equal(task.mask, (t < T).astype(float))
    for got, want in zip((task.X, task.Xd, task.Xdd), (P, V, A)):
        np.testing.assert_allclose(got[:, :3], want, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got[:, 3], 0.0)  # psi = 0 throughout
    acc = np.linalg.norm(task.Xdd, axis=1)
    assert a_max * (1 - 1e-9) <= acc.max() <= a_max * (1 + 1e-9)
    jerk = np.linalg.norm(np.diff(task.Xdd, axis=0), axis=1) / float(task.dt)  # mean-value bound
    assert j * (1 - 1e-9) <= jerk.max() <= j * (1 + 1e-9)
    speed = np.linalg.norm(task.Xd, axis=1)
    assert speed.max() <= max(tr.V_MOVE, GEO.v_release.max()) * (1 + 1e-12)
    # A finer sampling of the library's own profiles of every segment.
    for S, E, vl in _segments():
        if vl is not None:
            c = scurve(np.linalg.norm(E - S), vl, a_max, j)
            _, v, a, jk = _eval_lib(c, np.linspace(0, float(c.T), 4001))  # dt < 0.1 ms
            assert v.max() <= vl * (1 + 1e-12) and np.abs(a).max() <= a_max * (1 + 1e-12)
            assert np.abs(jk).max() <= j * (1 + 1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S1", "S2"])
def test_task_derivatives_match_central_differences(tasks, name):
    """Xd = dX/dt, Xdd = dXd/dt by central differences: with |jerk| <= j the O(dt^2) error of
    (X[k+1] - X[k-1]) / 2dt is <= j dt^2 / 6 everywhere (this needs X, Xd, Xdd continuous);
    for Xd it is 0 (round-off) away from jerk discontinuities and <= j dt / 2 next to one."""
    task, a_max = tasks[name], {"S1": S1, "S2": S2}[name]
    j, dt = a_max / tr.T_JERK, float(task.dt)
    t = np.asarray(task.t)
    X, Xd, Xdd = (np.asarray(x) for x in (task.X, task.Xd, task.Xdd))
    cd = lambda f: (f[2:] - f[:-2]) / (2 * dt)
    assert np.abs(cd(X) - Xd[1:-1]).max() <= j * dt**2 / 6 * (1 + 1e-6) + 1e-11
    err = np.abs(cd(Xd) - Xdd[1:-1]).max(1)
    assert err.max() <= j * dt / 2 * (1 + 1e-6) + 1e-9
    kinks = _reference(a_max, t[:1])[3]
    near = np.zeros(len(t), bool)
    idx = np.searchsorted(t, kinks)  # first sample >= kink: samples idx-1, idx see it in their stencil
    near[np.clip(np.concatenate([idx - 1, idx]), 0, len(t) - 1)] = True
    away = ~near[1:-1]
    assert away.mean() > 0.9
    assert err[away].max() <= 1e-9


@jax.jit
def _jacobian_and_jdot_qdot(robot, q, qd):
    return jax.vmap(lambda x, v: (dj.jacobian(robot, x), dj.jdot_qdot(robot, x, v)))(q, qd)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S1", "S2"])
def test_joint_reference(robot, tasks, name):
    """q = IK(X); qd, qdd against central differences of q, qd; qd = J^-1 Xd and
    qdd = J^-1 (Xdd - Jdot qd) with J from the forward model (on every 25th sample)."""
    task = tasks[name]
    dt = float(task.dt)
    q, qd, qdd = (np.asarray(x) for x in (task.q, task.qd, task.qdd))
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(q, dj.inverse_kinematics(robot, task.X), rtol=0, atol=1e-13)
    cd = lambda f: (f[2:] - f[:-2]) / (2 * dt)
    # O(dt^2) bound from the data: |error| <= dt^2 / 6 max|q'''|, q''' estimated by differences of qdd.
    q3 = np.abs(np.diff(qdd, axis=0)).max() / dt
    assert np.abs(cd(q) - qd[1:-1]).max() <= 1.5 * q3 * dt**2 / 6 + 1e-10
    assert np.abs(cd(qd) - qdd[1:-1]).max() <= 1.5 * q3 * dt / 2 + 1e-8
    sub = slice(0, None, 25)
    J, jdq = _jacobian_and_jdot_qdot(robot, task.q[sub], task.qd[sub])
    np.testing.assert_allclose(np.einsum("nij,nj->ni", J, qd[sub]), task.Xd[sub], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", J, qdd[sub]) + jdq, task.Xdd[sub], rtol=0, atol=1e-8)


def _landing(P, V, z_f, g=G):
    """Where a point mass released at P with velocity V crosses z = z_f on its way down."""
    tau = max(np.roots([-g / 2, V[2], P[2] - z_f]))  # z(tau) = P_z + V_z tau - g tau^2 / 2 = z_f
    return P[:2] + V[:2] * tau


@pytest.mark.parametrize("name", ["S1", "S2"])
def test_each_release_lands_on_target(tasks, name):
    """At t_ri the reference velocity throws a point mass onto P_f within 1 mm, and the release
    happens at the release point of the geometry (and with the geometry's speed)."""
    task = tasks[name]
    t = np.asarray(task.t)
    for i in range(8):
        k, tr_i = int(task.release_index[i]), float(task.release_times[i])
        assert t[k - 1] < tr_i <= t[k]
        P, V = _release_state(task, i)
        np.testing.assert_allclose(P, GEO.releases[i], atol=1e-7)
        np.testing.assert_allclose(np.linalg.norm(V), GEO.v_release[i], rtol=1e-9)
        assert np.linalg.norm(_landing(P, V, GEO.target[2]) - GEO.target[:2]) < 1e-3
    np.testing.assert_array_equal(task.target, GEO.target)


def test_s1_s2_same_releases_s2_shorter(tasks):
    """Same path and the same throws in S1 and S2 (DESIGN §5), only faster in S2."""
    for i in range(8):
        for a, b in zip(_release_state(tasks["S1"], i), _release_state(tasks["S2"], i)):
            np.testing.assert_allclose(a, b, atol=1e-7)
    assert float(tasks["S2"].duration) < float(tasks["S1"].duration) - 0.3
    assert float(tasks["S1"].duration) <= float(tasks["S1"].t[-1])  # the default horizon fits S1


@pytest.mark.parametrize("name", ["S1", "S2"])
def test_payload_schedule(tasks, name):
    """Objects 1..8 of 50, 100, 150, 200, 50, 100, 150, 200 g, object i carried from the moment the
    platform reaches P_i until its release (red in Fig. 2), nothing carried otherwise."""
    task, a_max = tasks[name], {"S1": S1, "S2": S2}[name]
    masses = np.array([50, 100, 150, 200, 50, 100, 150, 200]) * 1e-3
    obj, pay, X, t = np.asarray(task.obj), np.asarray(task.payload), np.asarray(task.X[:, :3]), np.asarray(task.t)
    np.testing.assert_allclose(pay, np.where(obj >= 0, masses[obj], 0.0), rtol=1e-15)
    arrive = _reference(a_max, t[:1])[4][2::3][:8]  # start of the rest at each pick
    for i in range(8):
        k = np.flatnonzero(obj == i)
        assert len(k) and np.all(np.diff(k) == 1)  # one contiguous block
        assert k[0] == np.searchsorted(t, arrive[i])  # picked on arrival at P_i ...
        np.testing.assert_allclose(X[k[0]], GEO.picks[i], atol=1e-15)
        assert k[-1] + 1 == int(task.release_index[i])  # ... carried until released
        assert np.linalg.norm(X[k[-1]] - GEO.picks[i]) < S_R[i] <= np.linalg.norm(X[k[-1] + 1] - GEO.picks[i])
    assert np.all(np.diff(obj[obj >= 0]) >= 0) and set(np.unique(obj)) == set(range(-1, 8))
    assert np.all(pay[np.asarray(task.mask) == 0] == 0)


@pytest.mark.slow
def test_vmap_over_a_max_equals_separate_calls(robot, tasks):
    """jax.vmap of pick_and_throw over a_max (fixed n_steps) gives the separate calls' samples
    within each mask; an infeasible a_max in the batch (4.0 G) gives NaN samples, not an error."""
    a = jnp.array([S1, 6.5 * G, S2, 4.0 * G])
    n = tasks["S1"].t.shape[0]
    batch = jax.vmap(lambda x: dj.pick_and_throw(x, robot, n_steps=n))(a)
    singles = [tasks["S1"], dj.pick_and_throw(6.5 * G, robot, n_steps=n), tasks["S2"]]
    for b, single in enumerate(singles):
        m = np.asarray(single.mask) > 0
        np.testing.assert_array_equal(batch.mask[b], single.mask)
        for f in ("X", "Xd", "Xdd", "q", "qd", "qdd", "payload", "obj"):
            np.testing.assert_allclose(
                getattr(batch, f)[b][m], getattr(single, f)[m], rtol=1e-12, atol=1e-12, err_msg=f
            )
        for f in ("release_times", "release_index", "duration"):
            np.testing.assert_allclose(getattr(batch, f)[b], getattr(single, f), rtol=1e-13, err_msg=f)
        np.testing.assert_allclose(batch.X[b][~m, :3], np.broadcast_to(GEO.P0, (int((~m).sum()), 3)), atol=1e-15)
    assert np.all(np.isnan(batch.X[3])) and np.all(np.isnan(batch.release_times[3]))
    # the same under jit, with the robot closed over (its waypoint check runs at trace time)
    jitted = jax.jit(jax.vmap(lambda x: dj.pick_and_throw(x, robot, n_steps=n)))(a)
    np.testing.assert_allclose(jitted.X[:3], batch.X[:3], rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- bad input


def _min_a_max():
    """Smallest a_max (j = a / T_JERK) whose ramp to each throw's v_r fits before P_ri (bisection)."""
    out = []
    for v, s in zip(GEO.v_release, S_R):
        lo, hi = 1.0, 100 * G
        for _ in range(200):
            a = (lo + hi) / 2
            lo, hi = (a, hi) if _accel(v, a, a / tr.T_JERK)[2] > s else (lo, a)
        out.append(hi)
    return max(out)


def test_a_max_too_low_names_the_throw_and_the_minimum(robot):
    a_min = _min_a_max()
    assert 4.19 * G < a_min <= 4.2 * G  # 4.2 G is the smallest a_max that throws (paper S1)
    for a in (4.0 * G, a_min * (1 - 1e-6)):
        with pytest.raises(ValueError, match=r"throw \d") as e:
            dj.pick_and_throw(a, robot)
        msg = str(e.value)
        i = int(re.search(r"throw (\d)", msg).group(1)) - 1
        assert _accel(GEO.v_release[i], a, a / tr.T_JERK)[2] > S_R[i]  # that throw really fails
        nums = [float(x) for x in re.findall(r"\d+\.\d+", msg)]
        assert any(abs(x - a_min) < 2e-3 for x in nums) or any(abs(x - a_min / G) < 2e-3 for x in nums), msg
    assert np.all(np.isfinite(dj.pick_and_throw(a_min * (1 + 1e-6), robot).X))  # just above: it works


@pytest.mark.parametrize("a", [0.0, -S1, np.nan, np.inf])
def test_bad_a_max_raises(robot, a):
    with pytest.raises(ValueError, match="a_max"):
        dj.pick_and_throw(a, robot)


def test_waypoint_outside_workspace_raises(robot):
    picks = GEO.picks.copy()
    picks[2] = [0.7, 0.0, -0.95]
    with pytest.raises(ValueError, match=r"P3\b.*outside the workspace"):
        dj.pick_and_throw(S1, robot, geo=GEO._replace(picks=picks))


# ---------------------------------------------------------------------------------- Fig. 2


@pytest.mark.slow
def test_plot_task_writes_png(tasks, tmp_path):
    from dcaljax.studies.plots import plot_task

    path = tmp_path / "fig2.png"
    plot_task(tasks["S1"], path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
