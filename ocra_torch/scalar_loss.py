"""FK + OCRA loss + analytic gradient for one configuration, in plain Python floats.

A single-frame solver (SciPy SLSQP) evaluates the loss and its gradient a few dozen times per
frame at batch size 1, where a tensor library spends its time dispatching, not computing. This
module evaluates exactly the maths of ``ocra_torch.kinematics`` + ``ocra_torch.loss_grad``
(module docstrings there) with Python floats: the aligned chain product, the loss terms in
the same order as ``ocra_torch.loss.ocra_terms`` and the gradient

    dL/dtheta_i = w_i . ( M_i - o_i x F_i + rho ),   M_i = sum_{j below i} R_j x g_j,   F_i = sum_{j below i} g_j

(revolute; ``w_i . F_i`` for prismatic joints), ``dL/dq = A^T dL/dtheta``. Values agree with
the tensor path to rounding (~1e-16 relative). A non-finite target or configuration gives a
NaN loss and a NaN gradient (the solver's sanitisation then applies, as for the tensor path).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .kinematics import FIXED, PRISMATIC, REVOLUTE
from .loss import LossConfig
from .robot import RobotModel

_TWO_OVER_PI = 2.0 / math.pi


def _quat_wxyz(m00, m01, m02, m10, m11, m12, m20, m21, m22):
    """``ocra_torch.rotations.matrix_to_quat_wxyz`` for one matrix (same branch, same arithmetic)."""
    sq = (1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22)
    k = 0
    for i in (1, 2, 3):
        if sq[i] > sq[k]:
            k = i
    r = math.sqrt(max(sq[k], 0.1))
    d = 2 * r
    if k == 0:
        return r * r / d, (m21 - m12) / d, (m02 - m20) / d, (m10 - m01) / d
    if k == 1:
        return (m21 - m12) / d, r * r / d, (m10 + m01) / d, (m02 + m20) / d
    if k == 2:
        return (m02 - m20) / d, (m10 + m01) / d, r * r / d, (m12 + m21) / d
    return (m10 - m01) / d, (m20 + m02) / d, (m21 + m12) / d, r * r / d


def _seg(px, py, pz, ax, ay, az, ux, uy, uz, uu):
    """Distance from p to the segment a + t u (t clipped; short segments measure from a):
    ``(d, t, nh)`` with nh the unit vector of ``p - a - t u`` (0 at d = 0)."""
    apx, apy, apz = px - ax, py - ay, pz - az
    if uu <= 1e-6:
        t = 0.0
    else:
        t = (apx * ux + apy * uy + apz * uz) / uu
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    vx, vy, vz = apx - t * ux, apy - t * uy, apz - t * uz
    d2 = vx * vx + vy * vy + vz * vz
    if d2 == 0.0:
        return 0.0, t, 0.0, 0.0, 0.0
    d = math.sqrt(d2)
    return d, t, vx / d, vy / d, vz / d


class ScalarObjective:
    """Loss and gradient of one configuration against one target, for a fixed robot and loss."""

    def __init__(self, model: RobotModel, cfg: LossConfig) -> None:
        spec = model.chain_spec
        self.cfg = cfg
        self.dof = model.dof
        self._frames = [
            (spec.kind[k], spec.theta_index[k], tuple(spec.G[k].ravel().tolist()), tuple(spec.pt[k].tolist()))
            for k in range(1, len(spec.kind))
        ]
        self._chain = tuple(model.frame_index(n) for n in model.chain_links)
        C_ee = spec.C[-1]
        self._C_ee_T = None if np.array_equal(C_ee, np.eye(3)) else tuple(C_ee.T.ravel().tolist())
        A, b = spec.A, spec.b
        self._identity = A.shape[0] == A.shape[1] and np.array_equal(A, np.eye(A.shape[0])) and not b.any()
        self._A_rows = [tuple((j, float(A[i, j])) for j in range(A.shape[1]) if A[i, j] != 0.0) for i in range(A.shape[0])]
        self._b = tuple(b.tolist())
        self._A_cols = [tuple((i, float(A[i, j])) for i in range(A.shape[0]) if A[i, j] != 0.0) for j in range(A.shape[1])]
        self._joint_frame = [k for k in range(len(spec.kind)) if spec.kind[k] != FIXED]
        self._joint_kind = [spec.kind[k] for k in self._joint_frame]
        # For each joint: the chain-point indices at or below its frame.
        self._below = [tuple(j for j, f in enumerate(self._chain) if f >= jf) for jf in self._joint_frame]
        self._target: tuple | None = None
        self._target_ok = False

    def set_target(self, s: Sequence[float], e: Sequence[float], h: Sequence[float], t_xyzw: Sequence[float]) -> None:
        """Shoulder, elbow, hand (m) and hand quaternion (x, y, z, w), root frame."""
        vals = [float(v) for v in (*s, *e, *h, *t_xyzw)]
        self._target_ok = all(math.isfinite(v) for v in vals)
        self._target = tuple(vals)

    # ---------------------------------------------------------------- evaluation
    def loss_and_grad(self, q: Sequence[float]) -> tuple[float, np.ndarray]:
        """``(L, dL/dq)`` at ``q`` (dof,)."""
        f, g = self._evaluate([float(v) for v in q])
        return f, np.array(g)

    def _evaluate(self, q: list) -> tuple[float, list]:
        if not self._target_ok or not all(math.isfinite(v) for v in q):
            return math.nan, [math.nan] * self.dof
        th = q if self._identity else [sum(a * q[j] for j, a in row) + b0 for row, b0 in zip(self._A_rows, self._b)]
        cfg = self.cfg
        # ---------------------------------------------------------------- FK (aligned chain product)
        pos = [(0.0, 0.0, 0.0)]
        w_joint, o_joint = [], []
        r00 = r11 = r22 = 1.0
        r01 = r02 = r10 = r12 = r20 = r21 = 0.0
        px = py = pz = 0.0
        for kind, ti, G, pt in self._frames:
            g00, g01, g02, g10, g11, g12, g20, g21, g22 = G
            tx, ty, tz = pt
            px, py, pz = (
                px + r00 * tx + r01 * ty + r02 * tz,
                py + r10 * tx + r11 * ty + r12 * tz,
                pz + r20 * tx + r21 * ty + r22 * tz,
            )
            m00 = r00 * g00 + r01 * g10 + r02 * g20
            m01 = r00 * g01 + r01 * g11 + r02 * g21
            m02 = r00 * g02 + r01 * g12 + r02 * g22
            m10 = r10 * g00 + r11 * g10 + r12 * g20
            m11 = r10 * g01 + r11 * g11 + r12 * g21
            m12 = r10 * g02 + r11 * g12 + r12 * g22
            m20 = r20 * g00 + r21 * g10 + r22 * g20
            m21 = r20 * g01 + r21 * g11 + r22 * g21
            m22 = r20 * g02 + r21 * g12 + r22 * g22
            if kind == REVOLUTE:
                c, sn = math.cos(th[ti]), math.sin(th[ti])
                m00, m01 = m00 * c + m01 * sn, m01 * c - m00 * sn
                m10, m11 = m10 * c + m11 * sn, m11 * c - m10 * sn
                m20, m21 = m20 * c + m21 * sn, m21 * c - m20 * sn
            elif kind == PRISMATIC:
                v = th[ti]
                px, py, pz = px + v * m02, py + v * m12, pz + v * m22
            if kind != FIXED:
                w_joint.append((m02, m12, m22))
                o_joint.append((px, py, pz))
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = m00, m01, m02, m10, m11, m12, m20, m21, m22
            pos.append((px, py, pz))
        if self._C_ee_T is not None:
            c00, c01, c02, c10, c11, c12, c20, c21, c22 = self._C_ee_T
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                r00 * c00 + r01 * c10 + r02 * c20, r00 * c01 + r01 * c11 + r02 * c21, r00 * c02 + r01 * c12 + r02 * c22,
                r10 * c00 + r11 * c10 + r12 * c20, r10 * c01 + r11 * c11 + r12 * c21, r10 * c02 + r11 * c12 + r12 * c22,
                r20 * c00 + r21 * c10 + r22 * c20, r20 * c01 + r21 * c11 + r22 * c21, r20 * c02 + r21 * c12 + r22 * c22,
            )  # fmt: skip
        R = [pos[f] for f in self._chain]
        m = len(R)
        sx, sy, sz, ex, ey, ez, hx, hy, hz, tqx, tqy, tqz, tqw = self._target

        # ---------------------------------------------------------------- lengths
        lenH = 0.0
        for (ax, ay, az), (bx, by, bz) in (((sx, sy, sz), (ex, ey, ez)), ((ex, ey, ez), (hx, hy, hz))):
            ux, uy, uz = bx - ax, by - ay, bz - az
            lenH += math.sqrt(ux * ux + uy * uy + uz * uz)
        segR = []  # (a, u, uu, |u|, unit u)
        lenR = 0.0
        for k in range(m - 1):
            ax, ay, az = R[k]
            bx, by, bz = R[k + 1]
            ux, uy, uz = bx - ax, by - ay, bz - az
            uu = ux * ux + uy * uy + uz * uz
            nu = math.sqrt(uu)
            lenR += nu
            segR.append((ax, ay, az, ux, uy, uz, uu, (ux / nu, uy / nu, uz / nu) if nu > 0 else (0.0, 0.0, 0.0)))
        length = lenH + lenR + 1e-8

        # ---------------------------------------------------------------- chain distances
        reference = cfg.kind == "reference"
        # human points (elbow, hand) -> robot segments
        cds, dcd = [], []  # dcd: per chain distance, list of (point index, gx, gy, gz)
        for qx, qy, qz in ((ex, ey, ez), (hx, hy, hz)):
            segs = [_seg(qx, qy, qz, a[0], a[1], a[2], a[3], a[4], a[5], a[6]) for a in segR]
            cd, w = self._softmin([sg[0] for sg in segs], reference)
            grads = []
            for i, (d, t, nx, ny, nz) in enumerate(segs):
                wi = w[i]
                if wi == 0.0 or d == 0.0:
                    continue
                lo, hi = -wi * (1.0 - t), -wi * t
                grads.append((i, lo * nx, lo * ny, lo * nz))
                grads.append((i + 1, hi * nx, hi * ny, hi * nz))
            cds.append(cd)
            dcd.append(grads)
        # robot points -> human segments
        hsegs = []
        for (ax, ay, az), (bx, by, bz) in (((sx, sy, sz), (ex, ey, ez)), ((ex, ey, ez), (hx, hy, hz))):
            ux, uy, uz = bx - ax, by - ay, bz - az
            hsegs.append((ax, ay, az, ux, uy, uz, ux * ux + uy * uy + uz * uz))
        for j, (qx, qy, qz) in enumerate(R):
            segs = [_seg(qx, qy, qz, *a) for a in hsegs]
            cd, w = self._softmin([sg[0] for sg in segs], reference)
            gx = gy = gz = 0.0
            for i, (d, _, nx, ny, nz) in enumerate(segs):
                wi = w[i]
                if wi != 0.0 and d != 0.0:
                    gx += wi * nx
                    gy += wi * ny
                    gz += wi * nz
            cds.append(cd)
            dcd.append([(j, gx, gy, gz)])
        n = len(cds)
        if reference:
            eps_s = sum(cds) / length
            coef = [1.0 / length] * n
        else:
            ncd = math.sqrt(sum(c * c for c in cds))
            eps_s = ncd * math.sqrt(n) / length
            coef = [math.sqrt(n) * c / ncd / length for c in cds] if ncd != 0.0 else [0.0] * n

        # ---------------------------------------------------------------- EE position and orientation
        eex, eey, eez = R[-1][0] - hx, R[-1][1] - hy, R[-1][2] - hz
        dee2 = eex * eex + eey * eey + eez * eez
        dee = math.sqrt(dee2)
        eps_ee = dee / length
        qw, qx_, qy_, qz_ = _quat_wxyz(r00, r01, r02, r10, r11, r12, r20, r21, r22)
        bw, bx, by, bz = tqw, -tqx, -tqy, -tqz
        w = qw * bw - qx_ * bx - qy_ * by - qz_ * bz
        vx = qw * bx + qx_ * bw + qy_ * bz - qz_ * by
        vy = qw * by - qx_ * bz + qy_ * bw + qz_ * bx
        vz = qw * bz + qx_ * by - qy_ * bx + qz_ * bw
        v2 = vx * vx + vy * vy + vz * vz
        if reference:
            y = math.sqrt(max(v2, 1e-12))
            live = v2 >= 1e-12
        else:
            y = math.sqrt(v2)
            live = v2 != 0.0
        x = abs(w)
        eps_o = _TWO_OVER_PI * math.atan2(y, x)
        total = cfg.alpha * eps_s**2 + cfg.beta * eps_o**2 + cfg.gamma * eps_ee**2

        # ---------------------------------------------------------------- dL/dR_j and rho
        a_s, a_o, a_ee = 2 * cfg.alpha * eps_s, 2 * cfg.beta * eps_o, 2 * cfg.gamma * eps_ee
        g = [[0.0, 0.0, 0.0] for _ in range(m)]
        for c, grads in zip(coef, dcd):
            k = a_s * c
            if k == 0.0:
                continue
            for j, gx, gy, gz in grads:
                gj = g[j]
                gj[0] += k * gx
                gj[1] += k * gy
                gj[2] += k * gz
        dl = -(a_s * eps_s + a_ee * eps_ee) / length  # dL/dl
        if dl != 0.0:
            for k, seg in enumerate(segR):
                ux, uy, uz = seg[7]
                g[k + 1][0] += dl * ux
                g[k + 1][1] += dl * uy
                g[k + 1][2] += dl * uz
                g[k][0] -= dl * ux
                g[k][1] -= dl * uy
                g[k][2] -= dl * uz
        if dee2 != 0.0 and a_ee != 0.0:
            k = a_ee / length / dee
            g[-1][0] += k * eex
            g[-1][1] += k * eey
            g[-1][2] += k * eez
        cy = w / (2 * y) if live else 0.0
        sgn = 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)
        ko = a_o * _TWO_OVER_PI * (x * cy + 0.5 * y * sgn) / (x * x + y * y)
        rho = (ko * vx, ko * vy, ko * vz)

        # ---------------------------------------------------------------- chain rule through the FK
        mx = [g[j][1] * R[j][2] - g[j][2] * R[j][1] for j in range(m)]  # R_j x g_j, negated below
        my = [g[j][2] * R[j][0] - g[j][0] * R[j][2] for j in range(m)]
        mz = [g[j][0] * R[j][1] - g[j][1] * R[j][0] for j in range(m)]
        d_theta = []
        for i, below in enumerate(self._below):
            Fx = Fy = Fz = 0.0
            Mx = My = Mz = 0.0
            for j in below:
                gj = g[j]
                Fx += gj[0]
                Fy += gj[1]
                Fz += gj[2]
                Mx -= mx[j]
                My -= my[j]
                Mz -= mz[j]
            wx, wy, wz = w_joint[i]
            if self._joint_kind[i] == REVOLUTE:
                ox, oy, oz = o_joint[i]
                tx = Mx - (oy * Fz - oz * Fy) + rho[0]
                ty = My - (oz * Fx - ox * Fz) + rho[1]
                tz = Mz - (ox * Fy - oy * Fx) + rho[2]
                d_theta.append(wx * tx + wy * ty + wz * tz)
            else:
                d_theta.append(wx * Fx + wy * Fy + wz * Fz)
        if self._identity:
            return total, d_theta
        return total, [sum(a * d_theta[i] for i, a in col) for col in self._A_cols]

    def _softmin(self, d: list, reference: bool) -> tuple[float, list]:
        cfg = self.cfg
        if reference:
            k = cfg.softmin_k_per_m
            lo = min(d)  # log-sum-exp, shifted by the minimum as torch.logsumexp does
            e = [math.exp(-k * (x - lo)) for x in d]
            s = sum(e)
            return -(math.log(s) - k * lo) / k, [x / s for x in e]
        p = cfg.softmin_power
        mn = min(d)
        r = [1.0 if x == 0.0 else mn / x for x in d]
        s = sum(x**p for x in r)
        scale = s ** (-1.0 / p)
        w = [0.0 if x == 0.0 else (ri * scale) ** (p + 1) for x, ri in zip(d, r)]
        return mn * scale, w
