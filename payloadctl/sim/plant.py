"""Multirotor with a suspended single or double pendulum: full nonlinear equations of motion.

Generalised coordinates q = [p_n, p_e, p_d, a1, b1, a2, b2]: the vehicle's centre of mass
(NED, point mass m_q) and, per pendulum link, two swing angles parametrising the unit vector
from the link's upper end to its mass,

    d(a, b) = [sin a cos b, sin b, cos a cos b]   (NED),

so that atan2(d_n, d_d) = a exactly (the canonical `swing_n`) and, for small angles,
atan2(d_e, d_d) ~ b (`swing_e`). The pivot sits `pivot_offset` below the centre of mass
along the body z axis, which points along minus the (lagged) thrust vector F, so the pivot
moves with the tilt: r_pivot = p + h z(F). Link masses: m1 at r_pivot + l1 d1, m2 at
r1 + l2 d2 (the elongated payload of thesis sec. 4.6.9).

Lagrange's equations for point masses r_i(q, t) with velocity r_i' = J_i q' + h z':

    M(q) q'' = sum_i J_i^T (f_i - m_i (J_i' q' + h z'')) + Q_damping,   M = sum_i m_i J_i^T J_i,

with f_i gravity and air drag on each mass plus the thrust F on the vehicle. The thrust
follows its setpoint through a first-order lag, F' = (F_sp - F) / tau. Coordinates that are
not active (east in 2D, the angles of absent links) are held fixed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..constants import GRAVITY

NQ = 7
NSTATE = 2 * NQ + 3  # q, q', F
#: parameter vector layout
P_MQ, P_M1, P_M2, P_L1, P_L2, P_H, P_C, P_KQ, P_KP, P_TAU = range(10)
NPARAM = 10


@njit(cache=True)
def _direction(a, b, ad, bd, d, da, db, h):
    """Unit vector d(a, b), its partials, and the velocity-product term of d''."""
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    d[0], d[1], d[2] = sa * cb, sb, ca * cb
    da[0], da[1], da[2] = ca * cb, 0.0, -sa * cb
    db[0], db[1], db[2] = -sa * sb, cb, -ca * sb
    h[0] = -sa * cb * ad * ad - 2.0 * ca * sb * ad * bd - sa * cb * bd * bd
    h[1] = -sb * bd * bd
    h[2] = -ca * cb * ad * ad + 2.0 * sa * sb * ad * bd - ca * cb * bd * bd


@njit(cache=True)
def _body_z(F, Fdot, Fddot, z, zd, zdd):
    """Body z axis z = -F/|F| and its first two time derivatives."""
    n = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
    ndot = 0.0
    for k in range(3):
        z[k] = -F[k] / n
        ndot += z[k] * (-Fdot[k])
    sdots = 0.0
    ssdd = 0.0
    for k in range(3):
        sdots += Fdot[k] * Fdot[k]
        ssdd += F[k] * Fddot[k]
    nddot = (sdots + ssdd) / n - ndot * ndot / n
    for k in range(3):
        s, sd, sdd = -F[k], -Fdot[k], -Fddot[k]
        zd[k] = sd / n - s * ndot / (n * n)
        zdd[k] = sdd / n - 2.0 * sd * ndot / (n * n) - s * nddot / (n * n) + 2.0 * s * ndot * ndot / (n * n * n)


@njit(cache=True)
def _drag(k, wind, v, out, m, gravity):
    """Gravity m g e_d plus quadratic drag k |w - v| (w - v) on one mass."""
    r0, r1, r2 = wind[0] - v[0], wind[1] - v[1], wind[2] - v[2]
    s = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    out[0] = k * s * r0
    out[1] = k * s * r1
    out[2] = k * s * r2 + m * gravity


@njit(cache=True)
def _cholesky_solve(M, b, n):
    """Solve M x = b in place (M symmetric positive definite, overwritten); b becomes x."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= M[j, k] * M[j, k]
        M[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / M[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= M[i, k] * b[k]
        b[i] = s / M[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= M[k, i] * b[k]
        b[i] = s / M[i, i]


@njit(cache=True)
def derivative(x, F_sp, wind, plant_parameters, active, dx, W):
    """dx = f(x) for the state x = [q, q', F]; W is a (12, 7) scratch array. Returns q'' in dx[7:14]."""
    mq, m1, m2 = plant_parameters[P_MQ], plant_parameters[P_M1], plant_parameters[P_M2]
    l1, l2, h, c = plant_parameters[P_L1], plant_parameters[P_L2], plant_parameters[P_H], plant_parameters[P_C]
    F = x[14:17]
    Fdot = W[0, 0:3]
    Fddot = W[0, 3:6]
    for k in range(3):
        Fdot[k] = (F_sp[k] - F[k]) / plant_parameters[P_TAU]
        Fddot[k] = -Fdot[k] / plant_parameters[P_TAU]
    z, zd, zdd = W[1, 0:3], W[1, 3:6], W[2, 0:3]
    _body_z(F, Fdot, Fddot, z, zd, zdd)
    d1, d1a, d1b, h1 = W[3, 0:3], W[3, 3:6], W[4, 0:3], W[4, 3:6]
    d2, d2a, d2b, h2 = W[5, 0:3], W[5, 3:6], W[6, 0:3], W[6, 3:6]
    qd = x[7:14]
    _direction(x[3], x[4], qd[3], qd[4], d1, d1a, d1b, h1)
    _direction(x[5], x[6], qd[5], qd[6], d2, d2a, d2b, h2)
    v1, v2, beta1, beta2 = W[7, 0:3], W[7, 3:6], W[8, 0:3], W[8, 3:6]
    for k in range(3):
        v1[k] = qd[k] + h * zd[k] + l1 * (d1a[k] * qd[3] + d1b[k] * qd[4])
        v2[k] = v1[k] + l2 * (d2a[k] * qd[5] + d2b[k] * qd[6])
        beta1[k] = h * zdd[k] + l1 * h1[k]
        beta2[k] = beta1[k] + l2 * h2[k]
    fq, f1, f2 = W[9, 0:3], W[9, 3:6], W[10, 0:3]
    _drag(plant_parameters[P_KQ], wind, qd[0:3], fq, mq, GRAVITY)
    for k in range(3):
        fq[k] += F[k]
    _drag(plant_parameters[P_KP], wind, v1, f1, m1, GRAVITY)
    _drag(plant_parameters[P_KP], wind, v2, f2, m2, GRAVITY)
    for k in range(3):  # effective forces on the link masses
        f1[k] -= m1 * beta1[k]
        f2[k] -= m2 * beta2[k]
    # generalised forces Q and mass matrix M (7 x 7), from the columns of J_1, J_2
    Q = dx[7:14]
    M = np.empty((NQ, NQ))
    J1 = np.zeros((3, NQ))
    J2 = np.zeros((3, NQ))
    for k in range(3):
        J1[k, k] = 1.0
        J2[k, k] = 1.0
        J1[k, 3] = J2[k, 3] = l1 * d1a[k]
        J1[k, 4] = J2[k, 4] = l1 * d1b[k]
        J2[k, 5] = l2 * d2a[k]
        J2[k, 6] = l2 * d2b[k]
    for j in range(NQ):
        s = 0.0
        for k in range(3):
            s += J1[k, j] * f1[k] + J2[k, j] * f2[k]
        if j < 3:
            s += fq[j]
        Q[j] = s
        for i in range(j, NQ):
            s = 0.0
            for k in range(3):
                s += m1 * J1[k, i] * J1[k, j] + m2 * J2[k, i] * J2[k, j]
            if i == j and j < 3:
                s += mq
            M[i, j] = s
            M[j, i] = s
    # pivot damping: joint 1 on the cable angle rates, joint 2 on the relative rates
    Q[3] -= c * qd[3]
    Q[4] -= c * qd[4]
    if active[5]:
        Q[3] += c * (qd[5] - qd[3])
        Q[5] -= c * (qd[5] - qd[3])
    if active[6]:
        Q[4] += c * (qd[6] - qd[4])
        Q[6] -= c * (qd[6] - qd[4])
    for j in range(NQ):
        if not active[j]:
            Q[j] = 0.0
            for i in range(NQ):
                M[i, j] = 0.0
                M[j, i] = 0.0
            M[j, j] = 1.0
    _cholesky_solve(M, Q, NQ)
    for j in range(NQ):
        dx[j] = qd[j] if active[j] else 0.0
    for k in range(3):
        dx[14 + k] = Fdot[k]


@njit(cache=True)
def energy(x, plant_parameters):
    """Kinetic plus gravitational energy, minus the work potential -F.p of a constant thrust [J]."""
    mq, m1, m2 = plant_parameters[P_MQ], plant_parameters[P_M1], plant_parameters[P_M2]
    l1, l2, h = plant_parameters[P_L1], plant_parameters[P_L2], plant_parameters[P_H]
    W = np.zeros((6, 3))
    d1, d1a, d1b, h1 = W[0], W[1], W[2], W[3]
    F = x[14:17]
    n = math.sqrt(F[0] ** 2 + F[1] ** 2 + F[2] ** 2)
    qd = x[7:14]
    _direction(x[3], x[4], qd[3], qd[4], d1, d1a, d1b, h1)
    r1 = np.empty(3)
    v1 = np.empty(3)
    for k in range(3):
        r1[k] = x[k] - h * F[k] / n + l1 * d1[k]
        v1[k] = qd[k] + l1 * (d1a[k] * qd[3] + d1b[k] * qd[4])
    d2, d2a, d2b, h2 = W[4], W[5], np.empty(3), np.empty(3)
    _direction(x[5], x[6], qd[5], qd[6], d2, d2a, d2b, h2)
    ke = 0.0
    pe = 0.0
    for k in range(3):
        r2 = r1[k] + l2 * d2[k]
        v2 = v1[k] + l2 * (d2a[k] * qd[5] + d2b[k] * qd[6])
        ke += 0.5 * (mq * qd[k] ** 2 + m1 * v1[k] ** 2 + m2 * v2 ** 2)
        pe -= F[k] * x[k]
        if k == 2:
            pe -= GRAVITY * (mq * x[2] + m1 * r1[2] + m2 * r2)
    return ke + pe
