"""FK + OCRA loss + analytic gradient in structure-of-arrays form: one ``(N,)`` tensor per scalar.

The maths is that of ``ocra_torch.scalar_loss`` (one configuration in Python floats), with each
float replaced by a tensor over N configurations and each branch by ``torch.where``. Every
operation is elementwise over the batch, with no reductions over small axes, no small matrix
products and no concatenations, so ``torch.compile`` fuses the whole evaluation into one loop
over the batch that keeps every intermediate in registers: the form in which a CPU (or GPU)
comes closest to its arithmetic peak. The robot's constants (the aligned fixed transforms, the
joint map) are Python floats folded into the code as it is traced: a product with an exact 0
or 1 disappears, so a URDF with axis-aligned joints costs far less than a general one.

Eager (uncompiled) this form runs one small kernel per scalar operation and is slow: it is
meant for compiled solvers (``ocra_torch.solvers.lbfgs_soa``); ``ocra_torch.fused`` is the
eager batched path. Values agree with both to rounding; the tests check it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .kinematics import FIXED, PRISMATIC, REVOLUTE
from .loss import LossConfig
from .robot import RobotModel

_TWO_OVER_PI = 2.0 / math.pi


def _is_c(x) -> bool:
    return isinstance(x, float)


def _mul(a, b):
    """``a * b`` with exact constants folded (0 drops the term, +-1 the product)."""
    if _is_c(a) and _is_c(b):
        return a * b
    if _is_c(b):
        a, b = b, a
    if _is_c(a):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return -b
    return a * b


def _add(a, b):
    if _is_c(a) and a == 0.0:
        return b
    if _is_c(b) and b == 0.0:
        return a
    return a + b


def _sub(a, b):
    if _is_c(b) and b == 0.0:
        return a
    if _is_c(a) and a == 0.0:
        return -b
    return a - b


def _dot3(a, b):
    return _add(_add(_mul(a[0], b[0]), _mul(a[1], b[1])), _mul(a[2], b[2]))


def _ipow(x: torch.Tensor, p: float) -> torch.Tensor:
    """``x ** p``, by repeated multiplication when p is a small positive integer."""
    if float(p).is_integer() and 1 <= p <= 16:
        k = int(p)
        out, base = None, x
        while k:
            if k & 1:
                out = base if out is None else out * base
            k >>= 1
            if k:
                base = base * base
        return out
    return x**p


def _where(c, a, b):
    return torch.where(c, a, b)


class SoaObjective:
    """Loss and gradient of N configurations (one tensor per joint) against N targets."""

    def __init__(self, model: RobotModel, cfg: LossConfig) -> None:
        spec = model.chain_spec
        self.cfg = cfg
        self.dof = model.dof
        self._frames = [
            (spec.kind[k], spec.theta_index[k], [float(v) for v in spec.G[k].ravel()], [float(v) for v in spec.pt[k]])
            for k in range(1, len(spec.kind))
        ]
        self._chain = tuple(model.frame_index(n) for n in model.chain_links)
        C_ee = spec.C[-1]
        self._C_ee_T = None if np.array_equal(C_ee, np.eye(3)) else [float(v) for v in C_ee.T.ravel()]
        A, b = spec.A, spec.b
        self._A_rows = [[(j, float(A[i, j])) for j in range(A.shape[1]) if A[i, j] != 0.0] for i in range(A.shape[0])]
        self._b = [float(v) for v in b]
        self._A_cols = [[(i, float(A[i, j])) for i in range(A.shape[0]) if A[i, j] != 0.0] for j in range(A.shape[1])]
        self._joint_frame = [k for k in range(len(spec.kind)) if spec.kind[k] != FIXED]
        self._joint_kind = [spec.kind[k] for k in self._joint_frame]
        self._below = [tuple(j for j, f in enumerate(self._chain) if f >= jf) for jf in self._joint_frame]

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def _seg(p, a, u, uu):
        """Distance from p to the segment a + t u: ``(d, t, nh)`` (as scalar_loss._seg, branch-free)."""
        ap = [_sub(p[i], a[i]) for i in range(3)]
        short = uu <= 1e-6
        t = _where(short, torch.zeros_like(uu), (_dot3(ap, u) / _where(short, torch.ones_like(uu), uu)).clamp(0.0, 1.0))
        v = [_sub(ap[i], _mul(t, u[i])) for i in range(3)]
        d2 = _dot3(v, v)
        zero = d2 == 0
        d = torch.sqrt(_where(zero, torch.ones_like(d2), d2))
        inv = _where(zero, torch.zeros_like(d2), 1.0 / d)
        d = _where(zero, torch.zeros_like(d2), d)
        return d, t, [v[i] * inv for i in range(3)]

    def _softmin(self, d: list):
        cfg = self.cfg
        lo = d[0]
        for x in d[1:]:
            lo = torch.minimum(lo, x)
        if cfg.kind == "reference":
            k = cfg.softmin_k_per_m
            e = [torch.exp(-k * (x - lo)) for x in d]
            s = e[0]
            for x in e[1:]:
                s = s + x
            inv = 1.0 / s
            return lo - torch.log(s) / k, [x * inv for x in e]
        p = cfg.softmin_power
        r = []
        for x in d:
            z = x == 0
            r.append(_where(z, torch.ones_like(x), lo / _where(z, torch.ones_like(x), x)))
        s = _ipow(r[0], p)
        for x in r[1:]:
            s = s + _ipow(x, p)
        scale = s ** (-1.0 / p)
        w = [_where(x == 0, torch.zeros_like(x), _ipow(ri * scale, p + 1)) for x, ri in zip(d, r)]
        return lo * scale, w

    @staticmethod
    def _quat(m):
        """``matrix_to_quat_wxyz`` for N matrices: the branch of the largest of the four squares."""
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
        sq = (1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22)
        cand = (
            (None, m21 - m12, m02 - m20, m10 - m01),
            (m21 - m12, None, m10 + m01, m02 + m20),
            (m02 - m20, m10 + m01, None, m12 + m21),
            (m10 - m01, m20 + m02, m21 + m12, None),
        )
        best = sq[0]
        k = torch.zeros_like(m00, dtype=torch.int8)
        for i in (1, 2, 3):
            better = sq[i] > best
            best = _where(better, sq[i], best)
            k = _where(better, torch.full_like(k, i), k)
        r = torch.sqrt(best.clamp(min=0.1))
        d = 2 * r
        out = []
        for comp in range(4):
            val = None
            for i in range(4):
                c = cand[i][comp]
                c = r * r if c is None else c
                val = c if val is None else _where(k == i, c, val)
            out.append(val / d)
        return out

    # ------------------------------------------------------------------ evaluation
    def loss_and_grad(self, q: list, tgt: list) -> tuple[torch.Tensor, list]:
        """``q``: ``dof`` tensors ``(N,)``; ``tgt``: 13 tensors (shoulder xyz, elbow xyz, hand xyz,
        quaternion xyzw). Returns ``(L (N,), [dL/dq_j (N,)])``."""
        cfg = self.cfg
        th = [
            _add(sum_(_mul(a, q[j]) for j, a in row), b0) if row else b0
            for row, b0 in zip(self._A_rows, self._b)
        ]
        # ---------------------------------------------------------------- FK
        R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        p = [0.0, 0.0, 0.0]
        pos = [list(p)]
        w_joint, o_joint = [], []
        for kind, ti, G, pt in self._frames:
            p = [_add(p[i], _add(_add(_mul(R[3 * i], pt[0]), _mul(R[3 * i + 1], pt[1])), _mul(R[3 * i + 2], pt[2]))) for i in range(3)]
            M = [
                _add(_add(_mul(R[3 * i], G[j]), _mul(R[3 * i + 1], G[3 + j])), _mul(R[3 * i + 2], G[6 + j]))
                for i in range(3)
                for j in range(3)
            ]
            if kind == REVOLUTE:
                t = th[ti]
                c, sn = (math.cos(t), math.sin(t)) if _is_c(t) else (torch.cos(t), torch.sin(t))
                for i in range(3):
                    a0, a1 = M[3 * i], M[3 * i + 1]
                    M[3 * i] = _add(_mul(a0, c), _mul(a1, sn))
                    M[3 * i + 1] = _sub(_mul(a1, c), _mul(a0, sn))
            elif kind == PRISMATIC:
                v = th[ti]
                p = [_add(p[i], _mul(v, M[3 * i + 2])) for i in range(3)]
            if kind != FIXED:
                w_joint.append((M[2], M[5], M[8]))
                o_joint.append(tuple(p))
            R = M
            pos.append(list(p))
        if self._C_ee_T is not None:
            C = self._C_ee_T
            R = [_add(_add(_mul(R[3 * i], C[j]), _mul(R[3 * i + 1], C[3 + j])), _mul(R[3 * i + 2], C[6 + j])) for i in range(3) for j in range(3)]
        ref = q[0]
        R = [x if torch.is_tensor(x) else torch.full_like(ref, x) for x in R]
        P = [[x if torch.is_tensor(x) else torch.full_like(ref, x) for x in pos[f]] for f in self._chain]
        m = len(P)
        s, e, h = tgt[0:3], tgt[3:6], tgt[6:9]
        tqx, tqy, tqz, tqw = tgt[9:13]

        # ---------------------------------------------------------------- lengths
        def norm3(u):
            n2 = _dot3(u, u)
            z = n2 == 0
            n = torch.sqrt(_where(z, torch.ones_like(n2), n2))
            return _where(z, torch.zeros_like(n2), n), _where(z, torch.zeros_like(n2), 1.0 / n)

        lenH = norm3([e[i] - s[i] for i in range(3)])[0] + norm3([h[i] - e[i] for i in range(3)])[0]
        segR = []
        lenR = None
        for k in range(m - 1):
            u = [P[k + 1][i] - P[k][i] for i in range(3)]
            nu, inv = norm3(u)
            lenR = nu if lenR is None else lenR + nu
            segR.append((P[k], u, _dot3(u, u), [u[i] * inv for i in range(3)]))
        length = lenH + lenR + 1e-8

        # ---------------------------------------------------------------- chain distances
        cds, dcd = [], []
        for pt_ in (e, h):
            segs = [self._seg(pt_, a, u, uu) for a, u, uu, _ in segR]
            cd, w = self._softmin([sg[0] for sg in segs])
            grads = []
            for i, (d, t, nh) in enumerate(segs):
                lo, hi = -w[i] * (1.0 - t), -w[i] * t
                grads.append((i, [lo * nh[c] for c in range(3)]))
                grads.append((i + 1, [hi * nh[c] for c in range(3)]))
            cds.append(cd)
            dcd.append(grads)
        hsegs = []
        for a, b in ((s, e), (e, h)):
            u = [b[i] - a[i] for i in range(3)]
            hsegs.append((a, u, _dot3(u, u)))
        for j in range(m):
            segs = [self._seg(P[j], a, u, uu) for a, u, uu in hsegs]
            cd, w = self._softmin([sg[0] for sg in segs])
            gvec = [sum_(w[i] * segs[i][2][c] for i in range(len(segs))) for c in range(3)]
            cds.append(cd)
            dcd.append([(j, gvec)])
        n = len(cds)
        if cfg.kind == "reference":
            eps_s = sum_(cds) / length
            coef = [1.0 / length] * n
        else:
            n2 = sum_(c * c for c in cds)
            z = n2 == 0
            ncd = _where(z, torch.zeros_like(n2), torch.sqrt(_where(z, torch.ones_like(n2), n2)))
            eps_s = ncd * math.sqrt(n) / length
            k = _where(z, torch.zeros_like(n2), math.sqrt(n) / _where(z, torch.ones_like(n2), ncd) / length)
            coef = [k * c for c in cds]

        # ---------------------------------------------------------------- EE
        ee = [P[-1][i] - h[i] for i in range(3)]
        dee, inv_dee = norm3(ee)
        eps_ee = dee / length
        qw, qx, qy, qz = self._quat(R)
        bw, bx, by, bz = tqw, -tqx, -tqy, -tqz
        w = qw * bw - qx * bx - qy * by - qz * bz
        vx = qw * bx + qx * bw + qy * bz - qz * by
        vy = qw * by - qx * bz + qy * bw + qz * bx
        vz = qw * bz + qx * by - qy * bx + qz * bw
        v2 = vx * vx + vy * vy + vz * vz
        if cfg.kind == "reference":
            y = torch.sqrt(v2.clamp(min=1e-12))
            live = v2 >= 1e-12
        else:
            live = v2 != 0
            y = _where(live, torch.sqrt(_where(live, v2, torch.ones_like(v2))), torch.zeros_like(v2))
        x = w.abs()
        eps_o = _TWO_OVER_PI * torch.atan2(y, x)
        total = cfg.alpha * eps_s * eps_s + cfg.beta * eps_o * eps_o + cfg.gamma * eps_ee * eps_ee

        # ---------------------------------------------------------------- dL/dR_j, rho
        a_s, a_o, a_ee = 2 * cfg.alpha * eps_s, 2 * cfg.beta * eps_o, 2 * cfg.gamma * eps_ee
        g = [[None, None, None] for _ in range(m)]

        def acc(j, vec, k):
            for c in range(3):
                term = k * vec[c]
                g[j][c] = term if g[j][c] is None else g[j][c] + term

        for c_, grads in zip(coef, dcd):
            k = a_s * c_
            for j, vec in grads:
                acc(j, vec, k)
        dl = -(a_s * eps_s + a_ee * eps_ee) / length
        for k, (_, _, _, uh) in enumerate(segR):
            acc(k + 1, uh, dl)
            acc(k, uh, -dl)
        acc(m - 1, ee, a_ee / length * inv_dee)
        cy = _where(live, w / (2 * _where(live, y, torch.ones_like(y))), torch.zeros_like(y))
        ko = a_o * _TWO_OVER_PI * (x * cy + 0.5 * y * torch.sign(w)) / (x * x + y * y)
        rho = (ko * vx, ko * vy, ko * vz)
        g = [[gc if gc is not None else torch.zeros_like(ref) for gc in gj] for gj in g]

        # ---------------------------------------------------------------- chain rule through the FK
        mom = [(P[j][1] * g[j][2] - P[j][2] * g[j][1], P[j][2] * g[j][0] - P[j][0] * g[j][2], P[j][0] * g[j][1] - P[j][1] * g[j][0]) for j in range(m)]
        d_theta = []
        for i, below in enumerate(self._below):
            F = [sum_(g[j][c] for j in below) for c in range(3)]
            wv = w_joint[i]
            if self._joint_kind[i] == REVOLUTE:
                Mv = [sum_(mom[j][c] for j in below) for c in range(3)]
                o = o_joint[i]
                tq = [
                    _add(_sub(Mv[0], _sub(_mul(o[1], F[2]), _mul(o[2], F[1]))), rho[0]),
                    _add(_sub(Mv[1], _sub(_mul(o[2], F[0]), _mul(o[0], F[2]))), rho[1]),
                    _add(_sub(Mv[2], _sub(_mul(o[0], F[1]), _mul(o[1], F[0]))), rho[2]),
                ]
                d_theta.append(_dot3(wv, tq))
            else:
                d_theta.append(_dot3(wv, F))
        grad = []
        for col in self._A_cols:
            gj = sum_(_mul(a, d_theta[i]) for i, a in col) if col else 0.0
            grad.append(gj if torch.is_tensor(gj) else torch.full_like(ref, gj))
        return total, grad


def sum_(items):
    """Sum of tensors and constants (a plain ``sum`` starts from int 0)."""
    out = 0.0
    for x in items:
        out = _add(out, x)
    return out
