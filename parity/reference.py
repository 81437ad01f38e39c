"""The reference OCRA retargeter: JAX + PyRoki, written as SPEC sections 3-5 describe it.

This is the system ocra-torch mirrors, kept faithful on purpose (no improvements): PyRoki
forward kinematics on a yourdfpy URDF in float64, the loss in jax.numpy exactly as SPEC
section 4 writes it, ``jax.value_and_grad`` under ``jit``, and SciPy SLSQP with the
reference's settings, sanitisation (non-finite loss -> 1e6, non-finite gradient entries
-> 0) and acceptance rule (success, or stopped on the iteration limit).

Joints are mapped by name: the optimised joints are ocra-torch's arm joints; every other
actuated joint PyRoki knows (grippers, fingers) is held at a fixed value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

# Only the result container and SciPy's exit code are shared: the maths stays independent.
from ..solvers.slsqp import ITERATION_LIMIT, SlsqpResult

try:
    import jax

    jax.config.update("jax_enable_x64", True)  # before Robot.from_urdf, or the robot stays float32
    import jax.numpy as jnp
    import pyroki
    import yourdfpy
except ImportError as exc:  # only without the extra
    raise ImportError(
        f"the parity reference needs the 'parity' extra (jax, almond-pyroki, yourdfpy): "
        f"pip install -e '.[parity]' ({exc})"
    ) from None

@dataclass(frozen=True)
class ReferenceSettings:
    alpha: float = 0.67
    beta: float = 0.33
    gamma: float = 1.34
    k_per_m: float = 10.0
    maxiter_cold: int = 50
    maxiter_warm: int = 10
    ftol: float = 1e-4


def _seg_dist(p, a, b):
    u = b - a
    uu = jnp.dot(u, u)
    t = jnp.where(uu > 1e-6, jnp.clip(jnp.dot(p - a, u) / uu, 0.0, 1.0), 0.0)
    return jnp.linalg.norm(p - (a + t * u))


def _chain_dist(p, P, k):
    d = jnp.stack([_seg_dist(p, P[i], P[i + 1]) for i in range(P.shape[0] - 1)])
    return -(1.0 / k) * jnp.log(jnp.sum(jnp.exp(-k * d)))


def _polyline_len(P):
    return sum(jnp.linalg.norm(P[i + 1] - P[i]) for i in range(P.shape[0] - 1))


def _quat_mul_wxyz(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def reference_terms(R, q_r_wxyz, s, e, h, t_xyzw, st: ReferenceSettings):
    """SPEC section 4 for one frame: robot chain R (m, 3), EE quaternion (w, x, y, z)."""
    H = jnp.stack([s, e, h])
    l = _polyline_len(H) + _polyline_len(R) + 1e-8
    eps_s = (
        _chain_dist(e, R, st.k_per_m)
        + _chain_dist(h, R, st.k_per_m)
        + sum(_chain_dist(R[j], H, st.k_per_m) for j in range(R.shape[0]))
    ) / l
    t_wxyz = jnp.stack([t_xyzw[3], t_xyzw[0], t_xyzw[1], t_xyzw[2]])
    conj = t_wxyz * jnp.array([1.0, -1.0, -1.0, -1.0])
    Qd = _quat_mul_wxyz(q_r_wxyz, conj)
    eps_o = 2.0 * jnp.arctan2(jnp.sqrt(jnp.maximum(Qd[1] ** 2 + Qd[2] ** 2 + Qd[3] ** 2, 1e-12)), jnp.abs(Qd[0])) / jnp.pi
    eps_ee = jnp.linalg.norm(R[-1] - h) / l
    total = st.alpha * eps_s**2 + st.beta * eps_o**2 + st.gamma * eps_ee**2
    return total, eps_s, eps_o, eps_ee


class ReferenceOCRA:
    """The reference retargeter for one robot, with an explicit chain-link list."""

    def __init__(
        self,
        urdf: str | Path,
        joint_names: Sequence[str],
        chain_links: Sequence[str],
        ee_link: str,
        settings: ReferenceSettings = ReferenceSettings(),
        held: Mapping[str, float] | None = None,
        q_ee_tool_wxyz: Sequence[float] | None = None,
    ) -> None:
        """``q_ee_tool_wxyz``: a fixed tool rotation after the EE link (quaternion w x y z; the
        reference system compares the EE link's own frame, the identity). With it, the same
        definition as a robot with ``tool_axes`` (ocra_torch.model.rotations.tool_rotation)."""
        urdf_model = yourdfpy.URDF.load(str(urdf), load_meshes=False, load_collision_meshes=False, build_scene_graph=True)
        self.robot = pyroki.Robot.from_urdf(urdf_model)
        self.settings = settings
        act = list(self.robot.joints.actuated_names)
        missing = [n for n in joint_names if n not in act]
        if missing:
            raise ValueError(f"joints {missing} are not actuated joints of {urdf} for PyRoki; it has {act}")
        self.joint_names = tuple(joint_names)
        self._arm_idx = jnp.array([act.index(n) for n in joint_names])
        lo = np.asarray(self.robot.joints.lower_limits)
        hi = np.asarray(self.robot.joints.upper_limits)
        full = np.clip(np.zeros(len(act)), lo, hi)
        for name, value in (held or {}).items():
            full[act.index(name)] = value
        self._full = jnp.asarray(full)
        links = list(self.robot.links.names)
        self._chain_idx = jnp.array([links.index(n) for n in chain_links])
        self._ee_idx = links.index(ee_link)
        q_tool = None if q_ee_tool_wxyz is None else jnp.asarray(q_ee_tool_wxyz, dtype=jnp.float64)
        idx = np.asarray(self._arm_idx)
        self.lower, self.upper = lo[idx], hi[idx]
        st = settings

        def fk(q):
            T = self.robot.forward_kinematics(self._full.at[self._arm_idx].set(q))
            q_ee = T[self._ee_idx, :4]
            return T[self._chain_idx, 4:], (q_ee if q_tool is None else _quat_mul_wxyz(q_ee, q_tool))

        def terms(q, s, e, h, t):
            R, q_ee = fk(q)
            return reference_terms(R, q_ee, s, e, h, t, st)

        def loss(q, s, e, h, t):
            return terms(q, s, e, h, t)[0]

        self._fk = jax.jit(fk)
        self._terms = jax.jit(terms)
        self._value_and_grad = jax.jit(jax.value_and_grad(loss))
        self._terms_batch = jax.jit(jax.vmap(terms))
        self._value_and_grad_batch = jax.jit(jax.vmap(jax.value_and_grad(loss)))
        self._fk_batch = jax.jit(jax.vmap(fk))

    # --------------------------------------------------------------- evaluation
    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(chain points (m, 3), EE quaternion (w, x, y, z)); batched over leading axis if 2-D."""
        f = self._fk_batch if np.ndim(q) == 2 else self._fk
        R, quat = f(jnp.asarray(q))
        return np.asarray(R), np.asarray(quat)

    def terms(self, q, s, e, h, t) -> tuple[np.ndarray, ...]:
        f = self._terms_batch if np.ndim(q) == 2 else self._terms
        return tuple(np.asarray(x) for x in f(*(jnp.asarray(a) for a in (q, s, e, h, t))))

    def value_and_grad(self, q, s, e, h, t) -> tuple[np.ndarray, np.ndarray]:
        f = self._value_and_grad_batch if np.ndim(q) == 2 else self._value_and_grad
        v, g = f(*(jnp.asarray(a) for a in (q, s, e, h, t)))
        return np.asarray(v), np.asarray(g)

    # --------------------------------------------------------------- solver
    def solve(self, target: tuple, q0, warm: bool = True, maxiter: int | None = None) -> SlsqpResult:
        """SciPy SLSQP on one frame; ``target`` = (s, e, h, t_xyzw) arrays."""
        from scipy.optimize import Bounds, minimize

        s, e, h, t = (jnp.asarray(a) for a in target)

        def fun(x):
            v, g = self._value_and_grad(jnp.asarray(x), s, e, h, t)
            v = float(v)
            g = np.asarray(g, dtype=np.float64)
            return (v if math.isfinite(v) else 1e6), np.where(np.isfinite(g), g, 0.0)

        st = self.settings
        it = maxiter if maxiter is not None else (st.maxiter_warm if warm else st.maxiter_cold)
        res = minimize(
            fun,
            np.clip(np.asarray(q0, dtype=np.float64), self.lower, self.upper),
            jac=True,
            method="SLSQP",
            bounds=Bounds(self.lower, self.upper, keep_feasible=True),
            options={"maxiter": it, "ftol": st.ftol},
        )
        accepted = bool(res.success) or res.status == ITERATION_LIMIT
        return SlsqpResult(np.asarray(res.x), float(res.fun), accepted, int(res.status), str(res.message), int(res.nfev), int(res.nit))
