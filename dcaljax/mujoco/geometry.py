"""The T3KR's geometry in NumPy float64 (docs/MODEL.md, *Kinematics*), for the MJCF generator and
the state assembly: chain frames, elbows E_i, attachment points C_i, nacelle bar points, and the
Cardan (two-hinge) elbow angles of a forearm rod. Shared by `mjcf` and `state`, written from the
paper's symbols, not from dcaljax's JAX code (the tests compare the two).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from ..model.robot import T3KR

S = np.array([1.0, -1.0, -1.0, 1.0])  # bar of chain i: +1 bar B (chains 1, 4), -1 bar A (chains 2, 3)
EZ = np.array([0.0, 0.0, 1.0])


def params(robot: T3KR) -> dict:
    """The robot's fields as Python floats; ValueError for a batched, traced or non-finite field."""
    out = {}
    for f in dataclasses.fields(robot):
        v = getattr(robot, f.name)
        try:
            a = np.asarray(v, float)
        except (TypeError, ValueError):
            raise ValueError(f"T3KR.{f.name} must be a concrete real number for MuJoCo, got {v!r}") from None
        if a.shape != () or not np.isfinite(a):
            raise ValueError(f"T3KR.{f.name} must be one finite number for MuJoCo, got {v!r}")
        out[f.name] = float(a)
    return out


class Frames(NamedTuple):
    """Per chain (arrays (4, 3)): rho_i radial unit vector, u_i = rho_i x e_z motor axis, A_i = R rho_i
    motor position, v_i attachment offset on its bar; half_m = m/2 = r cos alpha0 (half the central link)."""

    rho: np.ndarray
    u: np.ndarray
    A: np.ndarray
    v: np.ndarray
    half_m: float


def frames(p: dict) -> Frames:
    alpha = p["alpha0"] + np.arange(4) * np.pi / 2
    rho = np.stack([np.cos(alpha), np.sin(alpha), np.zeros(4)], -1)
    half_m = p["r"] * np.cos(p["alpha0"])
    v = p["r"] * rho - half_m * S[:, None] * np.array([1.0, 0.0, 0.0])
    return Frames(rho, np.cross(rho, EZ), p["R"] * rho, v, half_m)


def bar_dir(psi) -> np.ndarray:
    """e(psi) = (cos psi, sin psi, 0): the central link's direction."""
    return np.array([np.cos(psi), np.sin(psi), 0.0])


class Pose(NamedTuple):
    """The mechanism at pose X: elbows E (4, 3), attachments C (4, 3), bar points b_A, b_B (3,)
    (the central link's ends, p -/+ (m/2) e(psi)), rod directions d = (C - E) / |C - E| (4, 3)."""

    E: np.ndarray
    C: np.ndarray
    b_A: np.ndarray
    b_B: np.ndarray
    d: np.ndarray


def pose(p: dict, fr: Frames, X, q) -> Pose:
    """The mechanism at platform pose X (4,) with rear-arm angles q (4,) (q = IK(X) for an assembly)."""
    X, q = np.asarray(X, float), np.asarray(q, float)
    e = bar_dir(X[3])
    E = fr.A + p["L"] * (np.cos(q)[:, None] * fr.rho + np.sin(q)[:, None] * EZ)
    C = X[:3] + S[:, None] * fr.half_m * e + fr.v
    dC = C - E
    return Pose(E, C, X[:3] - fr.half_m * e, X[:3] + fr.half_m * e, dC / np.linalg.norm(dC, axis=1, keepdims=True))


def cardan_axes(u, d0):
    """Second elbow hinge w = u x d0 / |u x d0| and t = w x u, for rods of reference direction d0
    (4, 3); the rod's direction is d = R_u(beta) R_w(alpha2) d0 (docs/MODEL.md, *MuJoCo plant*)."""
    w = np.cross(u, d0)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    return w, np.cross(w, u)


def cardan_angles(u, d0, d):
    """(beta, alpha2) (4,) with d = R_u(beta) R_w(alpha2) d0: beta the rod's total rotation about u_i
    (arm angle change plus the first elbow hinge), alpha2 the second hinge, on the branch through the
    reference (the angle phi between u and the rod stays in (0, pi))."""
    w, t = cardan_axes(u, d0)
    phi0 = np.arccos(np.clip(np.sum(u * d0, 1), -1.0, 1.0))
    phi = np.arccos(np.clip(np.sum(u * d, 1), -1.0, 1.0))
    return np.arctan2(np.sum(d * w, 1), np.sum(d * t, 1)), phi - phi0
