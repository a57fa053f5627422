"""The estimator's inner loop, compiled: predict, update and output steps on plain arrays.

Why compiled (numba) and not numpy: the filter's matrices are small (30x30
at most, mostly 3x3 blocks), where numpy spends about a microsecond of call
overhead per operation and the arithmetic is nearly free; one reference
reading took some 200 numpy calls (about 200 µs), against the issue's
50 µs per measurement and a shop floor of 50 objects at 12k readings per
second on one core. These kernels do the same arithmetic in one call each,
and use the models' sparsity where it pays: a transition has a few
non-zeros per row, a reading's Jacobian touches 6 or 12 of the 30 states,
and an innovation covariance is inverted through its Cholesky factor.
They are the equations of `object_filter`, `component_filter` and `motion`
(whose docstrings give the model), written out on arrays: bodies as
`R (3x3), p, v, w`, mutated in place; the process noise as the flat
parameter vector of `process_params`. Same inputs, same output bits: no
fastmath, no parallelism.

Compiled on first use and cached next to this file (or in `NUMBA_CACHE_DIR`,
which the systemd unit points at its cache directory); a cold start costs a
few seconds once.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

CHI2_3_999 = 16.266  # 3 degrees of freedom, 99.9 %
FIX_DIM = 18  # fixture: [theta, p, v, w, acc, alpha]
TX0 = 18  # the transmitter's [theta, p, v, w] start here
DIM = 30

# process_params layout (ProcessNoise fields)
Q_F_ACC, Q_F_ANG, Q_F_ACC_OUT, Q_F_ANG_OUT = 0, 1, 2, 3
Q_T_ACC_MOV, Q_T_ANG_MOV, Q_T_ACC_STILL, Q_T_ANG_STILL = 4, 5, 6, 7
Q_T_SPEED, Q_F_W_TAU, Q_T_W_TAU, Q_T_V_TAU_OUT = 8, 9, 10, 11
Q_F_JERK, Q_F_ANGJERK, Q_F_ACC_TAU, Q_F_ACC_TAU_OUT = 12, 13, 14, 15
N_PARAMS = 16

_jit = njit(cache=True, nogil=True)

# the state index of each transmitter pose row's rate in the filter's transition: the
# rotation moves with the angular velocity, the position with the linear one (a body's
# error state is [theta, p, v, w])
_TX_POSE_RATE = np.array([TX0 + 9, TX0 + 10, TX0 + 11, TX0 + 6, TX0 + 7, TX0 + 8])


# ------------------------------------------------------------------ SO(3)


@_jit
def exp3(x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of the rotation vector (x, y, z), Rodrigues' formula."""
    th2 = x * x + y * y + z * z
    R = np.empty((3, 3))
    if th2 < 1e-16:
        R[0, 0], R[0, 1], R[0, 2] = 1.0, -z, y
        R[1, 0], R[1, 1], R[1, 2] = z, 1.0, -x
        R[2, 0], R[2, 1], R[2, 2] = -y, x, 1.0
        return R
    th = math.sqrt(th2)
    a = math.sin(th) / th
    b = (1.0 - math.cos(th)) / th2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y
    R[1, 0], R[1, 1], R[1, 2] = bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x
    R[2, 0], R[2, 1], R[2, 2] = bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y)
    return R


@_jit
def log3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of the rotation matrix R."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = max(-1.0, min(1.0, 0.5 * (tr - 1.0)))
    w = np.empty(3)
    w[0], w[1], w[2] = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    if c > 0.999999:
        return 0.5 * w
    th = math.atan2(0.5 * math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), c)
    if c > -0.99:
        return w * (0.5 * th / math.sin(th))
    # near 180 degrees: the symmetric part gives the axis
    best, i = -1e300, 0
    for k in range(3):
        if R[k, k] - c > best:
            best, i = R[k, k] - c, k
    axis = np.empty(3)
    for k in range(3):
        axis[k] = 0.5 * (R[k, i] + R[i, k]) - (c if k == i else 0.0)
    n = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    s = 1.0 / n
    if axis[0] * w[0] + axis[1] * w[1] + axis[2] * w[2] < 0:
        s = -s
    return axis * (s * th)


@_jit
def quat3(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of the quaternion (w, x, y, z), normalised first."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return R


@_jit
def mul3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B for 3x3 matrices (BLAS costs more than the product at this size)."""
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C


@_jit
def mul3t(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A.T @ B for 3x3 matrices."""
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
    return C


@_jit
def mv3(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A @ v for a 3x3 matrix."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[i, 0] * v[0] + A[i, 1] * v[1] + A[i, 2] * v[2]
    return out


@_jit
def mtv3(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A.T @ v for a 3x3 matrix."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[0, i] * v[0] + A[1, i] * v[1] + A[2, i] * v[2]
    return out


@_jit
def _skew_into(M: np.ndarray, r0: int, c0: int, v: np.ndarray, sign: float) -> None:
    """M[r0:r0+3, c0:c0+3] = sign * [v]x."""
    x, y, z = sign * v[0], sign * v[1], sign * v[2]
    M[r0, c0], M[r0, c0 + 1], M[r0, c0 + 2] = 0.0, -z, y
    M[r0 + 1, c0], M[r0 + 1, c0 + 1], M[r0 + 1, c0 + 2] = z, 0.0, -x
    M[r0 + 2, c0], M[r0 + 2, c0 + 1], M[r0 + 2, c0 + 2] = -y, x, 0.0


@_jit
def _rotate_left(R: np.ndarray, x: float, y: float, z: float) -> None:
    """R <- Exp((x, y, z)) @ R, in place."""
    R[:, :] = mul3(exp3(x, y, z), R)


# ------------------------------------------------------------------ object filter


@_jit
def _fill_body(F, Q, o, step_R, dt, decay, v_decay, accel_psd, angacc_psd) -> None:
    """One body's transition and white-acceleration noise blocks at offset o."""
    d1, d2, d3 = dt, dt * dt / 2.0, dt**3 / 3.0
    for i in range(3):
        for j in range(3):
            F[o + i, o + j] = step_R[i, j]
        F[o + i, o + 9 + i] = dt
        F[o + 3 + i, o + 6 + i] = dt
        F[o + 9 + i, o + 9 + i] = decay
        F[o + 6 + i, o + 6 + i] = v_decay
        Q[o + 3 + i, o + 3 + i] = accel_psd * d3
        Q[o + 3 + i, o + 6 + i] = accel_psd * d2
        Q[o + 6 + i, o + 3 + i] = accel_psd * d2
        Q[o + 6 + i, o + 6 + i] = accel_psd * d1
        Q[o + i, o + i] = angacc_psd * d3
        Q[o + i, o + 9 + i] = angacc_psd * d2
        Q[o + 9 + i, o + i] = angacc_psd * d2
        Q[o + 9 + i, o + 9 + i] = angacc_psd * d1


@_jit
def _fill_accelerations(F, Q, dt, decay, jerk, angjerk) -> None:
    """The fixture's acceleration couplings and their white-jerk noise."""
    half = 0.5 * dt * dt
    for i in range(3):
        F[i, 15 + i] = half
        F[3 + i, 12 + i] = half
        F[6 + i, 12 + i] = dt
        F[9 + i, 15 + i] = dt
        F[12 + i, 12 + i] = decay
        F[15 + i, 15 + i] = decay
        Q[12 + i, 12 + i] = jerk * dt
        Q[15 + i, 15 + i] = angjerk * dt


@_jit
def _fixture_rates(q: np.ndarray, freeze: bool) -> tuple[float, float, float]:
    """(acceleration time constant, accel PSD, angular accel PSD) in or out of an outage."""
    if freeze:
        return q[Q_F_ACC_TAU_OUT], q[Q_F_ACC_OUT], q[Q_F_ANG_OUT]
    return q[Q_F_ACC_TAU], q[Q_F_ACC], q[Q_F_ANG]


@_jit
def _sandwich(F: np.ndarray, P: np.ndarray, Q: np.ndarray, k: int) -> np.ndarray:
    """The top-left k x k block of F @ P @ F.T + Q, symmetric.

    A transition has a few non-zeros per row (a 3x3 rotation block, dt
    couplings, decays): multiplying only those costs a tenth of the dense
    products at the filter's 30 states.
    """
    n = F.shape[0]
    cols = np.empty((k, n), dtype=np.int64)  # only the first k rows of F take part
    count = np.zeros(k, dtype=np.int64)
    for i in range(k):
        for j in range(n):
            if F[i, j] != 0.0:
                cols[i, count[i]] = j
                count[i] += 1
    FP = np.zeros((k, n))  # the first k rows of F P
    for i in range(k):
        for c in range(count[i]):
            j = cols[i, c]
            f = F[i, j]
            for m in range(n):
                FP[i, m] += f * P[j, m]
    PFt = np.ascontiguousarray(FP.T)  # P F^T (P is symmetric), rows contiguous
    out = Q[:k, :k].copy()
    for j in range(k):  # the upper triangle, row j: F[j] (P F^T)[:, j:]
        for c in range(count[j]):
            m = cols[j, c]
            f = F[j, m]
            for i in range(j, k):
                out[j, i] += f * PFt[m, i]
    for i in range(k):
        for j in range(i + 1, k):
            out[j, i] = out[i, j]
    return out


@_jit
def object_predict(
    P,
    fR,
    fp,
    fv,
    fw,
    facc,
    falpha,
    has_tx,
    tR,
    tp,
    tv,
    tw,
    dt,
    q,
    freeze,
    tx_moving,
    walk_rate,
) -> float:
    """Carry the fixture (+ transmitter) and P forward by dt > 0; return the new tx_moving.

    `walk_rate` (1/s, outages only; 0: none): an outage begun with the worker walking on
    (`ObjectFilter.walk_rate_per_s`), whose transmitter's horizontal velocity then decays
    at this rate instead of coming to rest; its vertical velocity comes to rest as in any
    outage."""
    decay_f = math.exp(-dt / q[Q_F_W_TAU])
    tau_a, qa_f, qw_f = _fixture_rates(q, freeze)
    decay_a = math.exp(-dt / tau_a)
    half = 0.5 * dt * dt
    # constant acceleration over the step, exactly as the transition F below has it:
    # p + v dt + a dt^2/2, v + a dt, Exp(w dt) Exp(alpha dt^2/2) R, decay w + alpha dt
    step_f = mul3(
        exp3(fw[0] * dt, fw[1] * dt, fw[2] * dt),
        exp3(falpha[0] * half, falpha[1] * half, falpha[2] * half),
    )
    fR[:, :] = mul3(step_f, fR)
    for i in range(3):
        fp[i] += fv[i] * dt + facc[i] * half
        fv[i] += facc[i] * dt
        fw[i] = fw[i] * decay_f + falpha[i] * dt
        facc[i] *= decay_a
        falpha[i] *= decay_a
    F = np.eye(DIM)
    Q = np.zeros((DIM, DIM))
    _fill_body(F, Q, 0, step_f, dt, decay_f, 1.0, qa_f, qw_f)
    _fill_accelerations(F, Q, dt, decay_a, q[Q_F_JERK], q[Q_F_ANGJERK])
    if has_tx:
        if not freeze:
            # only while the laser pins the transmitter is its speed worth believing
            speed2 = tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2]
            tx_moving = min(1.0, speed2 / q[Q_T_SPEED] ** 2)
        m = tx_moving
        decay_t = math.exp(-dt / q[Q_T_W_TAU])
        v_decay = 1.0
        v_decay_z = 1.0
        if freeze:  # coming to rest, at once if it was already still, slowly if walking on
            tau_rest = q[Q_T_V_TAU_OUT] * m
            v_decay_z = math.exp(-dt / tau_rest) if tau_rest > 0.0 else 0.0
            v_decay = v_decay_z
            if walk_rate > 0.0:
                v_decay = math.exp(-dt * walk_rate)
        step_t = exp3(tw[0] * dt, tw[1] * dt, tw[2] * dt)
        tR[:, :] = mul3(step_t, tR)
        for i in range(3):
            tp[i] += tv[i] * dt
            tw[i] *= decay_t
            tv[i] *= v_decay if i < 2 else v_decay_z
        qa_t = q[Q_T_ACC_STILL] + m * (q[Q_T_ACC_MOV] - q[Q_T_ACC_STILL])
        qw_t = q[Q_T_ANG_STILL] + m * (q[Q_T_ANG_MOV] - q[Q_T_ANG_STILL])
        if freeze:
            # in an outage nothing tells the transmitter's motion from the head's bending: in
            # P it would soak the bend up; the bounded drift (outside P) widens the poses
            qa_t = 0.0
            qw_t = 0.0
        _fill_body(F, Q, TX0, step_t, dt, decay_t, v_decay, qa_t, qw_t)
        F[TX0 + 8, TX0 + 8] = v_decay_z  # the vertical velocity: at rest in any outage
    P[:, :] = _sandwich(F, P, Q, DIM)
    return tx_moving


@_jit
def _inject_body(dx, o, R, p, v, w) -> None:
    _rotate_left(R, dx[o], dx[o + 1], dx[o + 2])
    for i in range(3):
        p[i] += dx[o + 3 + i]
        v[i] += dx[o + 6 + i]
        w[i] += dx[o + 9 + i]


@_jit
def object_inject(dx, fR, fp, fv, fw, facc, falpha, has_tx, tR, tp, tv, tw) -> None:
    """Fold a 30-vector error estimate into the nominal state."""
    _inject_body(dx, 0, fR, fp, fv, fw)
    for i in range(3):
        facc[i] += dx[12 + i]
        falpha[i] += dx[15 + i]
    if has_tx:
        _inject_body(dx, TX0, tR, tp, tv, tw)


@_jit
def _columns(H: np.ndarray) -> np.ndarray:
    """The states a measurement model touches (H's non-zero columns)."""
    used = np.zeros(H.shape[1], dtype=np.bool_)
    for r in range(H.shape[0]):
        for j in range(H.shape[1]):
            if H[r, j] != 0.0:
                used[j] = True
    return np.flatnonzero(used)


@_jit
def _projections(P: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H P, H P H^T) over H's non-zero columns only (a reading touches 6 or 12 of 30)."""
    J = _columns(H)
    n, m = P.shape[0], H.shape[0]
    HP = np.zeros((m, n))
    for r in range(m):
        for j in J:
            h = H[r, j]
            if h != 0.0:
                for i in range(n):
                    HP[r, i] += h * P[j, i]
    HPH = np.zeros((m, m))
    for r in range(m):
        for s in range(m):
            acc = 0.0
            for j in J:
                acc += HP[r, j] * H[s, j]
            HPH[r, s] = acc
    return HP, HPH


@_jit
def _gain_update(P: np.ndarray, HP: np.ndarray, S: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P -= P H^T S^-1 H P (kept exactly symmetric), in place; return dx = P H^T S^-1 y.

    Through S's lower Cholesky factor L: with W = L^-1 H P the correction
    is W^T W and dx = W^T L^-1 y (no explicit inverse; row operations only).
    An S that is not positive definite (a P that rounding has spoilt) cannot
    be a measurement's covariance: the update is skipped (P untouched, dx
    zero) rather than turning the state into NaN.
    """
    m, n = HP.shape
    L = np.zeros((m, m))
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also NaN
            return np.zeros(n)
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, m):
            a = S[i, j]
            for k in range(j):
                a -= L[i, k] * L[j, k]
            L[i, j] = a / L[j, j]
    W = HP.copy()
    u = y.copy()
    for i in range(m):
        for k in range(i):
            lik = L[i, k]
            u[i] -= lik * u[k]
            for c in range(n):
                W[i, c] -= lik * W[k, c]
        inv = 1.0 / L[i, i]
        u[i] *= inv
        for c in range(n):
            W[i, c] *= inv
    dx = np.zeros(n)
    for r in range(m):
        ur = u[r]
        for c in range(n):
            dx[c] += ur * W[r, c]
    for i in range(n):
        for r in range(m):
            wi = W[r, i]
            for j in range(i, n):
                P[i, j] -= wi * W[r, j]
    for i in range(n):
        for j in range(i):
            P[i, j] = P[j, i]
    return dx


@_jit
def kalman_update(P: np.ndarray, H: np.ndarray, y: np.ndarray, Rm: np.ndarray, consider: bool):
    """Update P in place; return the error-state estimate dx.

    Short form `P - K H P`, symmetric. `consider`: Schmidt update, the
    fixture's rows of the gain are zeroed (the reading corrects the
    transmitter only) and the Joseph form keeps P right for that gain.
    """
    if not consider:
        HP, HPH = _projections(P, H)
        return _gain_update(P, HP, HPH + Rm, y)
    PHt = P @ H.T
    S = H @ PHt + Rm
    K = PHt @ np.linalg.inv(S)
    K[:FIX_DIM, :] = 0.0
    IKH = np.eye(DIM) - K @ H
    Pn = IKH @ P @ IKH.T + K @ Rm @ K.T
    P[:, :] = 0.5 * (Pn + Pn.T)
    return K @ y


@_jit
def _quad3(S: np.ndarray, r0: int, y: np.ndarray, y0: int, extra: float) -> float:
    """y[y0:y0+3] @ inv(S[r0:r0+3, r0:r0+3] + extra I) @ y[y0:y0+3] (symmetric S, by cofactors)."""
    a, b, c = S[r0, r0] + extra, S[r0, r0 + 1], S[r0, r0 + 2]
    d, e = S[r0 + 1, r0 + 1] + extra, S[r0 + 1, r0 + 2]
    f = S[r0 + 2, r0 + 2] + extra
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * C
    if not det > 0.0:  # not positive definite (or NaN): outside every gate
        return math.inf
    u, v, w = y[y0], y[y0 + 1], y[y0 + 2]
    return (A * u * u + D * v * v + F * w * w + 2.0 * (B * u * v + C * u * w + E * v * w)) / det


@_jit
def laser_model(fR, fp, s_fixture, z_world):
    """(y, H) of PTs `s_fixture` (n, 3) seen at `z_world` (n, 3): p_world = p + R s."""
    n = s_fixture.shape[0]
    y = np.empty(3 * n)
    H = np.zeros((3 * n, DIM))
    for k in range(n):
        Rs = mv3(fR, s_fixture[k])
        for i in range(3):
            y[3 * k + i] = z_world[k, i] - (fp[i] + Rs[i])
            H[3 * k + i, 3 + i] = 1.0
        _skew_into(H, 3 * k, 0, Rs, -1.0)
    return y, H


@_jit
def laser_gate(HPH: np.ndarray, y: np.ndarray, var: float) -> np.ndarray:
    """Per PT: is its innovation inside the 3-D 99.9 % gate? (HPH: H P H^T of all PTs)"""
    n = HPH.shape[0] // 3
    ok = np.empty(n, dtype=np.bool_)
    for k in range(n):
        ok[k] = _quad3(HPH, 3 * k, y, 3 * k, var) <= CHI2_3_999
    return ok


@_jit
def refrx_model(fR, fp, tR, tp, R_X, p_X, R_meas, p_meas):
    """(y, H) of a reference reading `T_tx_refrx = inv(T_world_tx) @ T_world_fixture @ X`."""
    R_hat = mul3t(tR, mul3(fR, R_X))
    Xp_w = mv3(fR, p_X)
    q = fp + Xp_w - tp
    p_hat = mtv3(tR, q)
    y = np.empty(6)
    y[:3] = log3(mul3t(R_hat, R_meas))
    y[3:] = p_meas - p_hat
    H = np.zeros((6, DIM))
    J = mul3t(mul3(fR, R_X), np.eye(3))  # (R_f R_X)^T
    Sx = np.zeros((3, 3))
    _skew_into(Sx, 0, 0, Xp_w, 1.0)
    Sq = np.zeros((3, 3))
    _skew_into(Sq, 0, 0, q, 1.0)
    A = mul3t(tR, Sx)
    B = mul3t(tR, Sq)
    for i in range(3):
        for j in range(3):
            H[i, j] = J[i, j]
            H[i, TX0 + j] = -J[i, j]
            H[3 + i, j] = -A[i, j]
            H[3 + i, 3 + j] = tR[j, i]
            H[3 + i, TX0 + j] = B[i, j]
            H[3 + i, TX0 + 3 + j] = -tR[j, i]
    return y, H


@_jit
def refrx_gate(HPH, y, var_r, var_p, robust):
    """(accepted, d2_rot, d2_pos, inflation) of a reference reading (HPH: H P H^T).

    Rotation and position are gated apart at the 3-D 99.9 % quantile; with
    `robust`, a reading outside is not dropped but its noise inflated until
    its innovation sits on the gate.
    """
    d2_rot = _quad3(HPH, 0, y, 0, var_r)
    d2_pos = _quad3(HPH, 3, y, 3, var_p)
    worst = max(d2_rot, d2_pos)
    inflation = 1.0
    if not math.isfinite(worst):  # an innovation covariance that is not one: no update
        return False, d2_rot, d2_pos, inflation
    if worst > CHI2_3_999:
        if not robust:
            return False, d2_rot, d2_pos, inflation
        inflation = worst / CHI2_3_999
        for _ in range(30):
            d2 = max(
                _quad3(HPH, 0, y, 0, var_r * inflation), _quad3(HPH, 3, y, 3, var_p * inflation)
            )
            if d2 <= CHI2_3_999:
                break
            inflation *= d2 / CHI2_3_999
    return True, d2_rot, d2_pos, inflation


@_jit
def fixture_at(P, fR, fp, fv, fw, facc, falpha, dt, q, freeze):
    """The fixture predicted dt > 0 ahead: (R, p, v, w, 6x6 pose covariance); state untouched."""
    half = 0.5 * dt * dt
    r = fw * dt + falpha * half
    R = mul3(exp3(r[0], r[1], r[2]), fR)
    p = fp + fv * dt + facc * half
    v = fv + facc * dt
    w = fw * math.exp(-dt / q[Q_F_W_TAU]) + falpha * dt
    tau_a, qa, qw = _fixture_rates(q, freeze)
    F = np.eye(FIX_DIM)
    Q = np.zeros((FIX_DIM, FIX_DIM))
    _fill_body(F, Q, 0, np.eye(3), dt, math.exp(-dt / q[Q_F_W_TAU]), 1.0, qa, qw)
    _fill_accelerations(F, Q, dt, math.exp(-dt / tau_a), q[Q_F_JERK], q[Q_F_ANGJERK])
    cov = _sandwich(F, P[:FIX_DIM, :FIX_DIM], Q, 6)
    return R, p, v, w, cov


@_jit
def rigid_misfit(pts_world: np.ndarray, idx: np.ndarray, dist_fixture: np.ndarray) -> float:
    """The largest |measured - designed| distance between two of the seen PTs (m)."""
    worst = 0.0
    n = pts_world.shape[0]
    for a in range(n):
        for b in range(a + 1, n):
            d = 0.0
            for i in range(3):
                d += (pts_world[a, i] - pts_world[b, i]) ** 2
            worst = max(worst, abs(math.sqrt(d) - dist_fixture[idx[a], idx[b]]))
    return worst


# ------------------------------------------------------------------ components


@_jit
def _cv_predict(P: np.ndarray, o: int, dt: float, q: float) -> None:
    """(var x, cov xv, var v) at P[o:o+3] after dt with white acceleration PSD q, in place."""
    pxx, pxv, pvv = P[o], P[o + 1], P[o + 2]
    P[o] = pxx + 2 * dt * pxv + dt * dt * pvv + q * dt**3 / 3
    P[o + 1] = pxv + dt * pvv + q * dt * dt / 2
    P[o + 2] = pvv + q * dt


@_jit
def _cv_var(P: np.ndarray, o: int, dt: float, q: float) -> float:
    pxx, pxv, pvv = P[o], P[o + 1], P[o + 2]
    return pxx + 2 * dt * pxv + dt * dt * pvv + q * dt**3 / 3


@_jit
def _scalar_update(P: np.ndarray, o: int, y2: float, var: float):
    """One axis's update shared by three axes, in place: (in gate, k0, k1). A reading
    outside the gate is down-weighted onto its edge (its noise grown until its innovation's
    squared distance is the gate's), so an outlier pulls no harder than a reading there."""
    pxx, pxv, pvv = P[o], P[o + 1], P[o + 2]
    ok = True
    if y2 / (pxx + var) > CHI2_3_999:
        ok = False
        var = y2 / CHI2_3_999 - pxx
    s = pxx + var
    k0, k1 = pxx / s, pxv / s
    P[o], P[o + 1], P[o + 2] = pxx - k0 * pxx, pxv - k0 * pxv, pvv - k1 * pxv
    return ok, k0, k1


@_jit
def component_update(R, p, v, w, Pc, dt, R_meas, p_meas, sig_p, sig_r, accel_psd, angacc_psd):
    """One reading into a component's constant-velocity body in the transmitter frame.

    Pc = [pos: var, cov, var v, rot: var, cov, var w] per axis. Returns
    whether the reading was inside the gate (else it was down-weighted).
    """
    if dt > 0:
        _rotate_left(R, w[0] * dt, w[1] * dt, w[2] * dt)
        for i in range(3):
            p[i] += v[i] * dt
        _cv_predict(Pc, 0, dt, accel_psd)
        _cv_predict(Pc, 3, dt, angacc_psd)
    y_r = log3(mul3(R_meas, R.T.copy()))
    y_p = p_meas - p
    ok_r, k0, k1 = _scalar_update(Pc, 3, float(y_r @ y_r), sig_r * sig_r)
    _rotate_left(R, k0 * y_r[0], k0 * y_r[1], k0 * y_r[2])
    for i in range(3):
        w[i] += k1 * y_r[i]
    ok_p, k0, k1 = _scalar_update(Pc, 0, float(y_p @ y_p), sig_p * sig_p)
    for i in range(3):
        p[i] += k0 * y_p[i]
        v[i] += k1 * y_p[i]
    return ok_r and ok_p


@_jit
def component_world(P, tR, tp, tv, tw, dt_tx, qa, qw, R, p, v, w, Pc, dt_c, accel_psd, angacc_psd):
    """A component's world pose, velocities and 6x6 covariance from the transmitter and its body.

    The transmitter and the component body are each carried to the instant
    (dt_tx, dt_c ahead of their states), the transmitter's pose covariance
    grown as the filter's prediction would grow it, and the component's
    isotropic covariance added (rotating it changes nothing).
    """
    Ppose = P[TX0 : TX0 + 6, TX0 : TX0 + 6].copy()
    if dt_tx > 0:
        tR2 = mul3(exp3(tw[0] * dt_tx, tw[1] * dt_tx, tw[2] * dt_tx), tR)
        tp2 = tp + tv * dt_tx
        d3 = dt_tx**3 / 3.0
        rate = _TX_POSE_RATE
        for i in range(6):
            for j in range(6):
                Ppose[i, j] += dt_tx * (P[TX0 + i, rate[j]] + P[rate[i], TX0 + j])
                Ppose[i, j] += dt_tx * dt_tx * P[rate[i], rate[j]]
        for i in range(3):
            Ppose[i, i] += qw * d3
            Ppose[3 + i, 3 + i] += qa * d3
    else:
        tR2 = tR.copy()
        tp2 = tp.copy()
    if dt_c > 0:
        bR = mul3(exp3(w[0] * dt_c, w[1] * dt_c, w[2] * dt_c), R)
        bp = p + v * dt_c
        var_rot = _cv_var(Pc, 3, dt_c, angacc_psd)
        var_pos = _cv_var(Pc, 0, dt_c, accel_psd)
    else:
        bR, bp, var_rot, var_pos = R.copy(), p.copy(), Pc[3], Pc[0]
    R_wc = mul3(tR2, bR)
    lever = mv3(tR2, bp)
    p_wc = tp2 + lever
    bv = mv3(tR2, v)
    bw = mv3(tR2, w)
    v_wc = np.empty(3)
    v_wc[0] = tv[0] + tw[1] * lever[2] - tw[2] * lever[1] + bv[0]
    v_wc[1] = tv[1] + tw[2] * lever[0] - tw[0] * lever[2] + bv[1]
    v_wc[2] = tv[2] + tw[0] * lever[1] - tw[1] * lever[0] + bv[2]
    w_wc = tw + bw
    # cov = J Ppose J^T, J = [[I, 0], [A, I]] with A = -[lever]x: rows 3-5 gain A times
    # rows 0-2, then columns 3-5 gain columns 0-2 times A^T (no 6x6 products)
    A = np.zeros((3, 3))
    _skew_into(A, 0, 0, lever, -1.0)
    cov = Ppose.copy()
    for i in range(3):
        for j in range(6):
            cov[3 + i, j] += A[i, 0] * Ppose[0, j] + A[i, 1] * Ppose[1, j] + A[i, 2] * Ppose[2, j]
    for i in range(6):
        c0, c1, c2 = cov[i, 0], cov[i, 1], cov[i, 2]
        for j in range(3):
            cov[i, 3 + j] += c0 * A[j, 0] + c1 * A[j, 1] + c2 * A[j, 2]
    for i in range(3):
        cov[i, i] += var_rot
        cov[3 + i, 3 + i] += var_pos
    return R_wc, p_wc, v_wc, w_wc, cov


# ------------------------------------------------------------------ on state vectors
#
# An object's nominal state is one vector x (X_DIM): the fixture's R (9, row-major),
# p, v, w, linear and angular acceleration, then the transmitter's R, p, v, w; a
# component's is c (C_DIM): R, p, v, w. One array per call keeps the calls cheap
# and a snapshot one copy.

X_DIM = 42
C_DIM = 18


@_jit
def _object_views(x):
    return (
        x[0:9].reshape((3, 3)),
        x[9:12],
        x[12:15],
        x[15:18],
        x[18:21],
        x[21:24],
        x[24:33].reshape((3, 3)),
        x[33:36],
        x[36:39],
        x[39:42],
    )


@_jit
def predict_x(P, x, has_tx, dt, q, freeze, tx_moving, walk_rate) -> float:
    """`object_predict` on a state vector."""
    fR, fp, fv, fw, facc, falpha, tR, tp, tv, tw = _object_views(x)
    return object_predict(
        P, fR, fp, fv, fw, facc, falpha, has_tx, tR, tp, tv, tw, dt, q, freeze, tx_moving,
        walk_rate,
    )  # fmt: skip


@_jit
def inject_x(dx, x, has_tx) -> None:
    """`object_inject` on a state vector."""
    fR, fp, fv, fw, facc, falpha, tR, tp, tv, tw = _object_views(x)
    object_inject(dx, fR, fp, fv, fw, facc, falpha, has_tx, tR, tp, tv, tw)


@_jit
def laser_update(P, x, has_tx, s_fixture, z_world, var, gate):
    """PTs seen in the world: gate each (if `gate`), update with those inside; which passed."""
    fR, fp = x[0:9].reshape((3, 3)), x[9:12]
    y, H = laser_model(fR, fp, s_fixture, z_world)
    HP, HPH = _projections(P, H)
    n = s_fixture.shape[0]
    ok = laser_gate(HPH, y, var) if gate else np.ones(n, dtype=np.bool_)
    m = 0
    for k in range(n):
        m += ok[k]
    if m == 0:
        return ok
    if m < n:
        rows = np.empty(3 * m, dtype=np.int64)
        j = 0
        for k in range(n):
            if ok[k]:
                for i in range(3):
                    rows[j] = 3 * k + i
                    j += 1
        HP = HP[rows].copy()
        HPH = HPH[rows][:, rows].copy()
        y = y[rows]
    for i in range(3 * m):
        HPH[i, i] += var
    dx = _gain_update(P, HP, HPH, y)
    inject_x(dx, x, has_tx)
    return ok


@_jit
def refrx_update(P, x, R_X, p_X, R_meas, p_meas, var_r, var_p, robust, consider):
    """A reference reading: model, gate, update; (accepted, d2_rot, d2_pos, inflation)."""
    fR, fp, _, _, _, _, tR, tp, _, _ = _object_views(x)
    y, H = refrx_model(fR, fp, tR, tp, R_X, p_X, R_meas, p_meas)
    HP, HPH = _projections(P, H)
    accepted, d2_rot, d2_pos, inflation = refrx_gate(HPH, y, var_r, var_p, robust)
    if accepted:
        Rm = np.zeros((6, 6))
        for i in range(3):
            Rm[i, i] = var_r * inflation
            Rm[3 + i, 3 + i] = var_p * inflation
        # a consider update needs the whole Joseph form; the usual one, the sparse gain
        dx = kalman_update(P, H, y, Rm, True) if consider else _gain_update(P, HP, HPH + Rm, y)
        inject_x(dx, x, True)
    return accepted, d2_rot, d2_pos, inflation


@_jit
def fixture_at_x(P, x, dt, q, freeze):
    """`fixture_at` on a state vector: (kinematics as `packed_kinematics`, 6x6 covariance)."""
    fR, fp, fv, fw, facc, falpha, _, _, _, _ = _object_views(x)
    R, p, v, w, cov = fixture_at(P, fR, fp, fv, fw, facc, falpha, dt, q, freeze)
    return packed_kinematics(R, p, v, w), cov


@_jit
def packed_kinematics(R, p, v, w) -> np.ndarray:
    """R (rows 0-2), p, v, w (rows 3, 4, 5) copied into one (6, 3) array.

    For the kernels that hand a pose back to Python: boxing each returned
    array costs ~0.3 µs, more than the arithmetic of a component's pose, and
    rows of one array are as good as four arrays to the caller
    (`unpack_kinematics`).
    """
    kin = np.empty((6, 3))
    for j in range(3):
        for i in range(3):
            kin[i, j] = R[i, j]
        kin[3, j] = p[j]
        kin[4, j] = v[j]
        kin[5, j] = w[j]
    return kin


def unpack_kinematics(kin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R 3x3, p, v, w) as views of a `packed_kinematics` array."""
    return kin[:3], kin[3], kin[4], kin[5]


@_jit
def component_update_c(c, Pc, dt, R_meas, p_meas, sig_p, sig_r, accel_psd, angacc_psd):
    """`component_update` on a component state vector."""
    return component_update(
        c[0:9].reshape((3, 3)), c[9:12], c[12:15], c[15:18], Pc, dt, R_meas, p_meas,
        sig_p, sig_r, accel_psd, angacc_psd,
    )  # fmt: skip


@_jit
def component_world_c(P, x, dt_tx, qa, qw, c, Pc, dt_c, accel_psd, angacc_psd):
    """`component_world` on the object's and the component's state vectors."""
    _, _, _, _, _, _, tR, tp, tv, tw = _object_views(x)
    return component_world(
        P, tR, tp, tv, tw, dt_tx, qa, qw, c[0:9].reshape((3, 3)), c[9:12], c[12:15],
        c[15:18], Pc, dt_c, accel_psd, angacc_psd,
    )  # fmt: skip


@_jit
def component_reading_c(c, Pc, dt, R_meas, p_meas, sig_p, sig_r, accel_psd, angacc_psd, P, x, dt_tx,
                        qa, qw):  # fmt: skip
    """`component_update_c`, then `component_world_c` at the reading's instant, in one call:
    (in gate, kinematics as `packed_kinematics`, cov). The body is at the reading after the
    update (or ahead of it, for a reading older than the body), so it is not carried any
    further."""
    ok = component_update_c(c, Pc, dt, R_meas, p_meas, sig_p, sig_r, accel_psd, angacc_psd)
    R, p, v, w, cov = component_world_c(P, x, dt_tx, qa, qw, c, Pc, 0.0, accel_psd, angacc_psd)
    return ok, packed_kinematics(R, p, v, w), cov


@_jit
def heading(c: float, s: float) -> np.ndarray:
    """The rotation about world z by the walking direction (cos, sin)."""
    R = np.zeros((3, 3))
    R[0, 0], R[0, 1], R[1, 0], R[1, 1], R[2, 2] = c, -s, s, c, 1.0
    return R


@_jit
def gait_learn(g, x, c, s, k) -> None:
    """The gait prior (g: its mean offset M = R_heading^T R_tx, 9 row-major, then the sway
    variance, 3) one averaging step k further, in place."""
    M, var = g[:9].reshape((3, 3)), g[9:12]
    offset = mul3t(heading(c, s), x[24:33].reshape((3, 3)))
    r = log3(mul3(offset, M.T.copy()))
    M[:, :] = mul3(exp3(k * r[0], k * r[1], k * r[2]), M)
    for i in range(3):
        var[i] += k * (r[i] * r[i] - var[i])


@_jit
def gait_apply(P, x, g, c, s, inflation) -> None:
    """`R_tx ~ R_heading M` as a measurement of the transmitter's rotation (sway `var`;
    g as `gait_learn` has it)."""
    M, var = g[:9].reshape((3, 3)), g[9:12]
    R_h = heading(c, s)
    y = log3(mul3(mul3(R_h, M), x[24:33].reshape((3, 3)).T.copy()))
    H = np.zeros((3, DIM))
    for i in range(3):
        H[i, TX0 + i] = 1.0
    Rm = R_h @ np.diag(var) @ R_h.T * inflation
    dx = kalman_update(P, H, y, Rm, False)
    inject_x(dx, x, True)


def process_params(noise) -> np.ndarray:
    """The ProcessNoise dataclass as the kernels' flat parameter vector."""
    q = np.empty(N_PARAMS)
    q[Q_F_ACC], q[Q_F_ANG] = noise.fixture_accel, noise.fixture_angacc
    q[Q_F_ACC_OUT], q[Q_F_ANG_OUT] = noise.fixture_accel_outage, noise.fixture_angacc_outage
    q[Q_T_ACC_MOV], q[Q_T_ANG_MOV] = noise.tx_accel_moving, noise.tx_angacc_moving
    q[Q_T_ACC_STILL], q[Q_T_ANG_STILL] = noise.tx_accel_still, noise.tx_angacc_still
    q[Q_T_SPEED] = noise.tx_moving_speed_m_s
    q[Q_F_W_TAU], q[Q_T_W_TAU] = noise.fixture_w_tau_s, noise.tx_w_tau_s
    q[Q_T_V_TAU_OUT] = noise.tx_v_tau_outage_s
    q[Q_F_JERK], q[Q_F_ANGJERK] = noise.fixture_jerk, noise.fixture_angjerk
    q[Q_F_ACC_TAU], q[Q_F_ACC_TAU_OUT] = noise.fixture_acc_tau_s, noise.fixture_acc_tau_outage_s
    return q


def warm_up() -> float:
    """Compile (or load from the cache) every kernel now, not at the first measurement.

    The daemon calls this before it opens its ports, so that the first
    poses are not late by the compilation; returns the seconds it took.
    """
    import time

    t0 = time.perf_counter()
    from hybridd.fusion.object_filter import ObjectFilter, ProcessNoise

    f = ObjectFilter(np.eye(4), ProcessNoise())
    eye = np.eye(3)
    f.init_fixture(0, eye.copy(), np.zeros(3), np.eye(6) * 1e-6)
    f.init_transmitter(eye.copy(), np.array([0.3, 0.0, 0.0]), 1e-3, 1e-3)
    pts = np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
    for freeze in (False, True):
        f.freeze_motion = freeze
        f.predict(f.t_ns + 5_000_000)
        f.laser_points(pts, pts, 2e-4, gate=True)
        f.laser_points(pts, pts, 2e-4, gate=False)
        for consider in (False, True):
            f.refrx(eye.copy(), np.array([0.3, 0, 0.0]), 1e-3, 1e-3, True, consider)
        f.fixture_at(f.t_ns + 1_000_000)
    rigid_misfit(pts, np.arange(3), np.zeros((3, 3)))
    c = np.zeros(C_DIM)
    c[0:9] = eye.ravel()
    Pc = np.ones(6)
    component_update_c(c, Pc, 0.005, eye, np.zeros(3), 1e-3, 1e-3, 1.0, 1.0)
    component_world_c(f.P, f.x, 0.001, 1.0, 1.0, c, Pc, 0.001, 1.0, 1.0)
    component_reading_c(c, Pc, 0.005, eye, np.zeros(3), 1e-3, 1e-3, 1.0, 1.0, f.P, f.x, 0.001,
                        1.0, 1.0)  # fmt: skip
    g = np.concatenate((np.eye(3).ravel(), np.ones(3) * 1e-4))
    gait_learn(g, f.x, 1.0, 0.0, 0.1)
    gait_apply(f.P, f.x, g, 1.0, 0.0, 2.0)
    log3(np.diag([1.0, -1.0, -1.0]))
    quat3(1.0, 0.0, 0.0, 0.0)
    return time.perf_counter() - t0
