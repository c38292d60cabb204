"""The condensed MPC quadratic program (numpy only: the onboard runner builds it on load).

Decision variables are the centred inputs over the horizon, u_0..u_{N-1} (stacked per step,
nu each), plus one slack per predicted step when the swing bound is soft; the delay-embedded
prediction x_k = A^k x_0 + sum_j A^(k-1-j) B u_j is folded into the cost, so the QP size does
not grow with the number of delays.

Cost: sum_{k=1}^{N-1} |C_v x_k - r_k|^2_Qv + |C_s x_k|^2_Qs + |C_s (x_k - x_{k-1}) / ts|^2_Qr
      +  |x_N - M_v r_N|^2_P
      + sum_k |u_k|^2_R + |u_k - u_{k-1}|^2_Rd  +  slack: w_q |e|^2 + w_l sum(e)
Constraints: u_min - u_bar <= u_k <= u_max - u_bar; |u_k - u_{k-1}| <= rate * ts;
|C_s x_k| <= swing_limit + e_k, e_k >= 0 (k = 1..N).
Each tick only the vectors change: q, l, u are affine in (x_0, r, u_prev); the reference is
either one value per velocity output held over the horizon, or a trajectory r_1..r_N (the
runner's reference generator, two degrees of freedom).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..linear import expand_model


@dataclass
class CondensedQP:
    """OSQP data of the condensed MPC. Vectors are affine: v = v0 + Vx x0 + Vr r + Vu u_prev."""

    hessian: np.ndarray  # (nz, nz) dense, symmetric: OSQP's P
    A: np.ndarray  # (m, nz) dense
    q0: np.ndarray
    q_x: np.ndarray
    q_r: np.ndarray  # (nz, nv): a reference held over the horizon
    q_u: np.ndarray
    l0: np.ndarray
    u0: np.ndarray
    bound_x: np.ndarray  # (m, n): state-dependent part of both l and u (swing rows)
    bound_u: np.ndarray  # (m, nu): u_prev-dependent part of both l and u (first rate rows)
    n_inputs: int
    horizon: int
    shift_variables: np.ndarray  # index of each variable's successor one step later (warm start)
    shift_rows: np.ndarray  # the same for the constraint rows (dual warm start)
    q_trajectory: np.ndarray  # (nz, N nv): a reference trajectory r_1..r_N, stacked per step

    def vectors(self, x0: np.ndarray, r: np.ndarray, u_prev: np.ndarray):
        """q, l, u of this tick (centred inputs); r holds nv values (held) or N nv (a trajectory)."""
        r = np.asarray(r, dtype=float).ravel()
        q = self.q0 + self.q_x @ x0 + (self.q_r if r.size == self.q_r.shape[1] else self.q_trajectory) @ r + self.q_u @ u_prev
        shift = self.bound_x @ x0 + self.bound_u @ u_prev
        return q, self.l0 + shift, self.u0 + shift


def prediction_matrices(A: np.ndarray, B: np.ndarray, horizon: int):
    """Phi (N, n, n) and Gamma (N, n, N*nu) with x_{k+1} = Phi[k] x0 + Gamma[k] U."""
    n, nu = B.shape
    phi = np.empty((horizon, n, n))
    gam = np.zeros((horizon, n, horizon * nu))
    power = np.eye(n)
    for k in range(horizon):
        power = A @ power
        phi[k] = power
        if k:
            gam[k, :, : k * nu] = A @ gam[k - 1, :, : k * nu]
        gam[k, :, k * nu : (k + 1) * nu] = B
    return phi, gam


def condense(design: dict) -> CondensedQP:
    """Build the QP from a controller design (the `model`, `weights`, `bounds` of a controller file).

    design keys: A (n, n), B (n, nu), C (ny, n), velocity_outputs, swing_outputs (index lists
    into the outputs), output_to_state (n, ny), terminal_cost (n, n), horizon, ts, u_bar (nu,),
    weights {velocity, swing, swing_rate, input, input_rate, slack_quadratic, slack_linear},
    bounds {accel_min, accel_max, rate_limit, swing_limit (None for no bound)}.
    """
    A, B, C = (np.asarray(design[k], dtype=float) for k in ("A", "B", "C"))
    n, nu = B.shape
    N = int(design["horizon"])
    ts = float(design["ts"])
    iv, isw = list(design["velocity_outputs"]), list(design["swing_outputs"])
    w, bnd = design["weights"], design["bounds"]
    u_bar = np.asarray(design["u_bar"], dtype=float)
    Pt = np.asarray(design["terminal_cost"], dtype=float)
    Mv = np.asarray(design["output_to_state"], dtype=float)[:, iv]  # state of a steady velocity
    Cv, Cs = C[iv], C[isw]
    nv = len(iv)
    phi, gam = prediction_matrices(A, B, N)

    nU = N * nu
    H = np.zeros((nU, nU))
    qx = np.zeros((nU, n))
    qr = np.zeros((nU, N * nv))  # per step of the reference trajectory
    Qv = float(w["velocity"]) * np.eye(nv)
    Qs = float(w["swing"]) * np.eye(len(isw))
    for k in range(N - 1):  # stage costs on x_1..x_{N-1}
        Gv, Gs = Cv @ gam[k], Cs @ gam[k]
        H += Gv.T @ Qv @ Gv + Gs.T @ Qs @ Gs
        qx += Gv.T @ Qv @ Cv @ phi[k] + Gs.T @ Qs @ Cs @ phi[k]
        qr[:, k * nv:(k + 1) * nv] -= Gv.T @ Qv
    wr = float(w.get("swing_rate", 0.0))
    if wr > 0:  # swing-rate penalty on (C_s x_k - C_s x_{k-1}) / ts, k = 1..N-1: damps oscillation, not the lean
        Qr = wr / ts**2 * np.eye(len(isw))
        for k in range(N - 1):
            Gd = Cs @ (gam[k] - (gam[k - 1] if k else 0.0))
            Fd = Cs @ (phi[k] - (phi[k - 1] if k else np.eye(n)))
            H += Gd.T @ Qr @ Gd
            qx += Gd.T @ Qr @ Fd
    GN = gam[N - 1]
    H += GN.T @ Pt @ GN
    qx += GN.T @ Pt @ phi[N - 1]
    qr[:, (N - 1) * nv:] -= GN.T @ Pt @ Mv
    H += float(w["input"]) * np.eye(nU)
    # rate penalty: D U - E u_prev, D the first-difference operator per input
    D = np.eye(nU) - np.eye(nU, k=-nu)
    E = np.zeros((nU, nu))
    E[:nu] = np.eye(nu)
    rd = float(w["input_rate"])
    H += rd * D.T @ D
    qu = -rd * D.T @ E

    soft = bnd.get("swing_limit") is not None and len(isw) > 0
    ns = N if soft else 0
    nz = nU + ns
    hessian = np.zeros((nz, nz))
    hessian[:nU, :nU] = H
    rows, lo, hi, bx, bu = [], [], [], [], []
    # input bounds (absolute acceleration, u_bar added back)
    rows.append(np.hstack([np.eye(nU), np.zeros((nU, ns))]))
    lo.append(np.full(nU, float(bnd["accel_min"])) - np.tile(u_bar, N))
    hi.append(np.full(nU, float(bnd["accel_max"])) - np.tile(u_bar, N))
    bx.append(np.zeros((nU, n)))
    bu.append(np.zeros((nU, nu)))
    # rate bounds
    step = float(bnd["rate_limit"]) * ts
    rows.append(np.hstack([D, np.zeros((nU, ns))]))
    lo.append(np.full(nU, -step))
    hi.append(np.full(nU, step))
    bx.append(np.zeros((nU, n)))
    bu.append(E)
    q_slack = np.zeros(0)
    if soft:
        hessian[nU:, nU:] = float(w["slack_quadratic"]) * np.eye(ns)
        q_slack = np.full(ns, float(w["slack_linear"]))
        smax = float(bnd["swing_limit"])
        ones = np.zeros((N * len(isw), ns))
        for k in range(N):
            ones[k * len(isw) : (k + 1) * len(isw), k] = 1.0
        Gs_all = np.vstack([Cs @ gam[k] for k in range(N)])
        Ps_all = np.vstack([Cs @ phi[k] for k in range(N)])
        m = Gs_all.shape[0]
        rows.append(np.hstack([Gs_all, -ones]))  # s - e <= smax
        lo.append(np.full(m, -np.inf))
        hi.append(np.full(m, smax))
        bx.append(-Ps_all)
        bu.append(np.zeros((m, nu)))
        rows.append(np.hstack([Gs_all, ones]))  # s + e >= -smax
        lo.append(np.full(m, -smax))
        hi.append(np.full(m, np.inf))
        bx.append(-Ps_all)
        bu.append(np.zeros((m, nu)))
        rows.append(np.hstack([np.zeros((ns, nU)), np.eye(ns)]))  # e >= 0
        lo.append(np.zeros(ns))
        hi.append(np.full(ns, np.inf))
        bx.append(np.zeros((ns, n)))
        bu.append(np.zeros((ns, nu)))

    def successor(count: int, per_step: int, offset: int) -> np.ndarray:
        idx = np.arange(count)
        return offset + np.minimum(idx + per_step, count - per_step + idx % per_step)

    shift_vars = [successor(nU, nu, 0)] + ([successor(ns, 1, nU)] if ns else [])
    shift_rows = [successor(nU, nu, 0), successor(nU, nu, nU)]
    if soft:
        m = N * len(isw)
        shift_rows += [successor(m, len(isw), 2 * nU), successor(m, len(isw), 2 * nU + m), successor(ns, 1, 2 * nU + 2 * m)]

    def pad(M):
        return np.vstack([M, np.zeros((ns,) + M.shape[1:])]) if ns else M

    q_x, q_t, q_u = pad(qx), pad(qr), pad(qu)
    q_const = np.concatenate([np.zeros(nU), q_slack])
    hessian = 0.5 * (hessian + hessian.T)
    return CondensedQP(
        hessian=hessian,
        A=np.vstack(rows),
        q0=q_const,
        q_x=q_x,
        q_r=q_t.reshape(nz, N, nv).sum(axis=1),
        q_u=q_u,
        l0=np.concatenate(lo),
        u0=np.concatenate(hi),
        bound_x=np.vstack(bx),
        bound_u=np.vstack(bu),
        n_inputs=nu,
        horizon=N,
        shift_variables=np.concatenate(shift_vars),
        shift_rows=np.concatenate(shift_rows),
        q_trajectory=q_t,
    )


def augment_disturbance(A, B, C, M, terminal_cost):
    """Add a constant input disturbance d to the state, x+ = A x + B (u + d), for offset-free
    tracking (drag, wind, a wrong u_bar); the terminal cost does not weigh d."""
    n, nu = B.shape
    Aa = np.block([[A, B], [np.zeros((nu, n)), np.eye(nu)]])
    Ba = np.vstack([B, np.zeros((nu, nu))])
    Ca = np.hstack([C, np.zeros((C.shape[0], nu))])
    Ma = np.vstack([M, np.zeros((nu, M.shape[1]))])
    Pa = np.zeros((n + nu, n + nu))
    Pa[:n, :n] = terminal_cost
    return Aa, Ba, Ca, Ma, Pa


def design_of(document: dict) -> dict:
    """The `condense` input of a controller file (the model augmented with the estimator's
    input disturbance when the file asks for it)."""
    A, B, C, M = expand_model(document["model"])
    terminal_cost = np.asarray(document["terminal_cost"], dtype=float)
    if document["estimator"].get("input_disturbance"):
        A, B, C, M, terminal_cost = augment_disturbance(A, B, C, M, terminal_cost)
    return {
        "A": A,
        "B": B,
        "C": C,
        "output_to_state": M,
        "velocity_outputs": document["roles"]["velocity_outputs"],
        "swing_outputs": document["roles"]["swing_outputs"],
        "terminal_cost": terminal_cost,
        "horizon": document["horizon"],
        "ts": document["ts"],
        "u_bar": document["u_bar"],
        "weights": document["weights"],
        "bounds": document["bounds"],
    }
