"""Branch selection, velocity enforcement and retiming on hand-made candidate sets."""

import numpy as np
import pytest

from ocra_torch.command.jerk import JerkLimitConfig
from ocra_torch.command.metrics import joint_steps, velocity_violations
from ocra_torch.offline.sequence import SequenceConfig, select_path, unwrap_path

V = np.array([1.0, 2.0])
BOUNDED = np.array([False, False])


def two_branches(T=50, dt=0.1):
    """Branch A moves slowly; branch B is a copy offset by 3 rad on joint 0.

    Per frame, B scores slightly better on odd frames and A on even frames: the
    per-frame best alternates between branches (a 3 rad jump every step)."""
    t = np.arange(T) * dt
    a = np.stack([0.2 * np.sin(t), 0.1 * t], axis=1)
    b = a + np.array([3.0, 0.0])
    cand = np.stack([a, b], axis=1)  # (T, 2, 2)
    loss = np.where(np.arange(T)[:, None] % 2 == 0, [[0.010, 0.011]], [[0.011, 0.010]])
    return t, cand, loss


def test_select_path_stays_on_one_branch():
    t, cand, loss = two_branches()
    greedy = loss.argmin(1)
    assert len(set(greedy)) == 2  # the per-frame best jumps
    pick = select_path(cand, loss, t, V, BOUNDED, SequenceConfig())
    assert len(set(pick)) == 1
    path = cand[np.arange(len(t)), pick]
    assert not velocity_violations(path, t, V, BOUNDED).any()
    assert velocity_violations(cand[np.arange(len(t)), greedy], t, V, BOUNDED).all()


def test_select_path_takes_a_clearly_better_branch_when_it_can_reach_it():
    t, cand, loss = two_branches()
    loss = loss.copy()
    loss[:, 1] = 0.0  # B is far better everywhere: start there and stay
    pick = select_path(cand, loss, t, V, BOUNDED, SequenceConfig())
    assert (pick == 1).all()
    # ... unless the previous chunk ended on A: then a 3 rad jump costs more than the gain
    pick = select_path(cand, loss * 0 + np.array([0.0, 1e-4]), t, V, BOUNDED, SequenceConfig(), q_prev=cand[0, 0], t_prev=-0.1)
    assert (pick == 0).all()


def test_select_path_skips_gaps():
    t, cand, loss = two_branches()
    loss = loss.copy()
    loss[10:13] = np.nan
    pick = select_path(cand, loss, t, V, BOUNDED, SequenceConfig())
    assert (pick[10:13] == -1).all() and (pick[:10] >= 0).all() and (pick[13:] >= 0).all()
    assert len(set(pick[pick >= 0])) == 1


def test_continuous_joints_wrap_and_unwrap():
    cont = np.array([True, False])
    q = np.array([[3.1, 0.0], [-3.1, 0.0], [-2.9, 0.0]])  # crosses +-pi by small steps
    d = joint_steps(q, cont)
    assert np.allclose(d[:, 0], [2 * np.pi - 6.2, 0.2])
    u = unwrap_path(q, cont)
    assert np.allclose(np.diff(u[:, 0]), [2 * np.pi - 6.2, 0.2])
    assert np.allclose(np.sin(u[:, 0]), np.sin(q[:, 0]))
    assert not velocity_violations(q, np.arange(3) * 0.1, np.array([3.0, 3.0]), cont).any()
    assert velocity_violations(q, np.arange(3) * 0.1, np.array([3.0, 3.0]), ~cont).any()


def test_config_errors():
    with pytest.raises(ValueError, match="timing"):
        SequenceConfig(timing="fast")
    with pytest.raises(ValueError, match="velocity_scale"):
        SequenceConfig(command=JerkLimitConfig(velocity_scale=0))
