"""The strongest plain-NumPy version of the Monte Carlo workload, for the benchmarks.

The paper's scenario (cart2link, SMC + NDO with `sat`, continuous timing,
RK4) for a batch of perturbed plants, vectorized over the batch: every
operation acts on arrays of shape (N,); the 3×3 systems are solved in closed
form (adjugate / determinant), the reference and the paper's disturbance are
evaluated once per stage for the whole batch, and sin/cos of the joint angles
are shared between the true plant and the nominal model. Returns the
per-sample RMS tracking error so the result can be checked against mmjax.
"""

from __future__ import annotations

import numpy as np


def _mass(p, s1, c2, s12):
    a = p["m1"] * p["lc1"] + p["m2"] * p["l1"]
    b = p["m2"] * p["lc2"]
    m00 = p["m0"] + p["m1"] + p["m2"]
    m01 = -a * s1 - b * s12
    m02 = -b * s12
    m22 = p["m2"] * p["lc2"] ** 2 + p["J2"]
    m12 = m22 + p["m2"] * p["l1"] * p["lc2"] * c2
    m11 = p["m1"] * p["lc1"] ** 2 + p["J1"] + p["m2"] * (p["l1"] ** 2 + 2 * p["l1"] * p["lc2"] * c2) + m22
    return m00, m01, m02, m11, m12, m22


def _bias(p, c1, s2, c12, w1, w2):
    """C q̇ + G."""
    a = p["m1"] * p["lc1"] + p["m2"] * p["l1"]
    b = p["m2"] * p["lc2"]
    e = p["m2"] * p["l1"] * p["lc2"] * s2
    g = p["g"]
    h0 = -a * c1 * w1 * w1 - b * c12 * (w1 + w2) ** 2
    g2 = g * b * c12
    h1 = -e * (2 * w1 * w2 + w2 * w2) + g * a * c1 + g2
    h2 = e * w1 * w1 + g2
    return h0, h1, h2


def _solve(m, r):
    """Solve the symmetric 3×3 system m x = r in closed form (adjugate / determinant)."""
    m00, m01, m02, m11, m12, m22 = m
    r0, r1, r2 = r
    a00 = m11 * m22 - m12 * m12
    a01 = m02 * m12 - m01 * m22
    a02 = m01 * m12 - m02 * m11
    a11 = m00 * m22 - m02 * m02
    a12 = m01 * m02 - m00 * m12
    a22 = m00 * m11 - m01 * m01
    inv_det = 1.0 / (m00 * a00 + m01 * a01 + m02 * a02)
    return (
        (a00 * r0 + a01 * r1 + a02 * r2) * inv_det,
        (a01 * r0 + a11 * r1 + a12 * r2) * inv_det,
        (a02 * r0 + a12 * r1 + a22 * r2) * inv_det,
    )


def run(true_params: dict, nominal: dict, gains: dict, n_steps: int, dt: float = 1e-3, dtype=np.float64):
    """Closed-loop RK4 for a batch; true_params: name -> (N,) arrays; returns rms_z1 (N, 3)."""
    p = {k: np.asarray(v, dtype) for k, v in true_params.items()}
    ph = {k: dtype(v) for k, v in nominal.items()}
    N = len(p["m0"])
    c1g, kg, hg, eta, phi = (dtype(gains[k]) for k in ("c1", "k", "h", "eta", "phi"))
    L0 = [dtype(x) for x in gains["L0"]]
    zeros = lambda: np.zeros(N, dtype)  # noqa: E731
    state = [zeros() for _ in range(9)]  # q(3), qd(3), xi(3)
    sse = [zeros() for _ in range(3)]

    def deriv(x, t):
        q0, q1, q2, w0, w1, w2, x0, x1, x2 = x
        st, ct = np.sin(t), np.cos(t)  # reference sin t on every channel, shared
        qd_, qdd_ = ct, -st
        s1, c1 = np.sin(q1), np.cos(q1)
        s2, c2 = np.sin(q2), np.cos(q2)
        s12, c12 = s1 * c2 + c1 * s2, c1 * c2 - s1 * s2
        mh = _mass(ph, s1, c2, s12)
        bh = _bias(ph, c1, s2, c12, w1, w2)
        # observer estimate, controller
        dh = (x0 + L0[0] * w0, x1 + L0[1] * w1, x2 + L0[2] * w2)
        v = []
        for qi, wi in ((q0, w0), (q1, w1), (q2, w2)):
            z1, z1d = qi - st, wi - qd_
            s = kg * z1 + z1d + c1g * z1
            v.append(qdd_ - (kg + c1g) * z1d - hg * s - eta * np.clip(s / phi, -1.0, 1.0))
        m00, m01, m02, m11, m12, m22 = mh
        tau = (
            m00 * v[0] + m01 * v[1] + m02 * v[2] + bh[0] - dh[0],
            m01 * v[0] + m11 * v[1] + m12 * v[2] + bh[1] - dh[1],
            m02 * v[0] + m12 * v[1] + m22 * v[2] + bh[2] - dh[2],
        )
        d = 5.0 + 0.15 * np.sin(t)  # the paper's disturbance, shared
        # true plant
        m = _mass(p, s1, c2, s12)
        b = _bias(p, c1, s2, c12, w1, w2)
        qdd = _solve(m, (tau[0] + d - b[0], tau[1] + d - b[1], tau[2] + d - b[2]))
        # observer
        inner = _solve(
            mh, (x0 + L0[0] * w0 + tau[0] - bh[0], x1 + L0[1] * w1 + tau[1] - bh[1], x2 + L0[2] * w2 + tau[2] - bh[2])
        )
        dxi = (-L0[0] * inner[0], -L0[1] * inner[1], -L0[2] * inner[2])
        return [w0, w1, w2, *qdd, *dxi], (q0 - st, q1 - st, q2 - st)

    for i in range(n_steps):
        t = dtype(i * dt)
        k1, z = deriv(state, t)
        k2, _ = deriv([x + (dt / 2) * k for x, k in zip(state, k1, strict=True)], t + dt / 2)
        k3, _ = deriv([x + (dt / 2) * k for x, k in zip(state, k2, strict=True)], t + dt / 2)
        k4, _ = deriv([x + dt * k for x, k in zip(state, k3, strict=True)], t + dt)
        state = [x + (dt / 6) * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True)]
        for j in range(3):
            sse[j] += z[j] * z[j]
    return np.sqrt(np.stack(sse, 1) / n_steps)
