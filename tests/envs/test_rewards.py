"""Tests of marl_manip.envs.rewards against hand-computed values of the seed paper's eqs. (1), (2).

The hand computations are written out in the tests (L1 distances coordinate by coordinate, angles
from geometry), and rotations of 3+ grasp points come from SciPy's ``Rotation``, not from the
package.
"""

from __future__ import annotations

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from marl_manip.envs.rewards import (
    carry_rewards,
    l1_distance,
    object_rotation_angle,
    posture_angle,
    rs1,
    rs2,
    system_reward,
)

EXACT_ATOL = 1e-12  # float64 arithmetic of a handful of terms
ANGLE_ATOL = 1e-6  # rad; acos near 1 (Kabsch path) loses about half the float64 digits
SMALL_ANGLE_RTOL = 1e-6  # relative accuracy of posture_angle for a 1e-7 rad angle (atan2 form)

F64 = torch.float64


def t(*values) -> torch.Tensor:
    return torch.tensor(values, dtype=F64)


# Two end effectors and targets with every term worked out by hand:
#   p^1 - p^2 = (0.2, 0, 0), target difference (0, 0.2, 0): a = pi/2.
#   d1 = |0.1-0.05| + |0-0.1| + |0-0.02| = 0.17;  d2 = |-0.1-0.05| + |0+0.1| + |0-0.02| = 0.27.
P = torch.stack([t(0.1, 0.0, 0.0), t(-0.1, 0.0, 0.0)])
P_TARGET = torch.stack([t(0.05, 0.1, 0.02), t(0.05, -0.1, 0.02)])
D1, D2, A = 0.17, 0.27, math.pi / 2


# ---------------------------------------------------------------------------- l1_distance
def test_l1_distance_hand_value():
    value = l1_distance(t(1.0, -2.0, 3.0), t(0.5, 0.5, 0.5))
    assert value.item() == pytest.approx(0.5 + 2.5 + 2.5, abs=EXACT_ATOL), "||p - q||_1 wrong"


def test_l1_distance_broadcasts_over_batch():
    p = torch.stack([t(1.0, 0.0, 0.0), t(0.0, -2.0, 1.0)])  # [2, 3]
    value = l1_distance(p, torch.zeros(3, dtype=F64))
    assert value.shape == (2,), f"expected one distance per row, got shape {tuple(value.shape)}"
    torch.testing.assert_close(value, t(1.0, 3.0), atol=EXACT_ATOL, rtol=0)


# ---------------------------------------------------------------------------- posture_angle
ORIGIN = t(0.0, 0.0, 0.0)
X, Y = t(1.0, 0.0, 0.0), t(0.0, 1.0, 0.0)


@pytest.mark.parametrize(
    ("current", "target", "expected"),
    [
        (X, Y, math.pi / 2),  # 90 degrees
        (X, 3.0 * X, 0.0),  # parallel, different length: 0 degrees
        (X, -X, math.pi),  # opposite: 180 degrees
        (X, X + Y, math.pi / 4),  # 45 degrees
        (t(0.0, 0.0, 2.0), t(1.0, 1.0, 0.0), math.pi / 2),  # 90 degrees out of plane
    ],
    ids=["90deg", "0deg", "180deg", "45deg", "90deg-3d"],
)
def test_posture_angle_hand_values(current, target, expected):
    # posture_angle(p1, p2, t1, t2) is the angle between p1 - p2 and t1 - t2; offset both pairs so
    # the differences, not the points, carry the geometry.
    shift = t(0.3, -0.2, 0.5)
    value = posture_angle(current + shift, shift, target - shift, -shift)
    assert value.item() == pytest.approx(expected, abs=EXACT_ATOL), (
        f"angle between {current.tolist()} and {target.tolist()} should be {expected}"
    )


def test_posture_angle_accurate_for_tiny_angles():
    eps = 1e-7
    value = posture_angle(X, ORIGIN, t(1.0, eps, 0.0), ORIGIN)  # angle atan(eps) ~ eps
    assert value.item() == pytest.approx(math.atan(eps), rel=SMALL_ANGLE_RTOL), (
        "posture_angle loses accuracy near 0 (arccos-style cancellation?)"
    )


@pytest.mark.parametrize(
    ("p1", "p2", "t1", "t2"),
    [(X, X, Y, ORIGIN), (X, ORIGIN, Y, Y), (X, X, Y, Y)],
    ids=["zero-current", "zero-target", "both-zero"],
)
def test_posture_angle_zero_length_vectors_are_finite(p1, p2, t1, t2):
    value = posture_angle(p1, p2, t1, t2)
    assert torch.isfinite(value).all(), f"zero-length vector gave {value}"
    assert 0.0 <= value.item() <= math.pi, f"angle {value.item()} outside [0, pi]"


def test_posture_angle_is_symmetric_in_the_pairs():
    p1, p2, t1, t2 = t(0.1, 0.2, 0.3), t(-0.3, 0.1, 0.0), t(0.0, 0.5, 0.1), t(0.2, -0.1, 0.4)
    torch.testing.assert_close(posture_angle(p1, p2, t1, t2), posture_angle(t1, t2, p1, p2))


# ---------------------------------------------------------------------------- object_rotation_angle
PLATE = torch.stack([t(0.2, 0.0, 0.3), t(-0.1, 0.17, 0.3), t(-0.1, -0.17, 0.31)])  # N = 3
SQUARE = torch.stack([t(0.2, 0.0, 0.3), t(0.0, 0.2, 0.3), t(-0.2, 0.0, 0.3), t(0.0, -0.2, 0.3)])


def rotate(points: torch.Tensor, angle: float, axis, shift) -> torch.Tensor:
    """Rigidly move ``points [N, 3]``: rotate by ``angle`` about ``axis`` through their centroid,
    then translate by ``shift`` (SciPy's rotation, independent of the package's Kabsch)."""
    axis = torch.tensor(axis, dtype=F64)
    rot = torch.from_numpy(Rotation.from_rotvec((angle * axis / axis.norm()).numpy()).as_matrix())
    centre = points.mean(0)
    return centre + (points - centre) @ rot.T + torch.tensor(shift, dtype=F64)


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.2, 2.5])
@pytest.mark.parametrize("points", [PLATE, SQUARE], ids=["N3", "N4"])
def test_object_rotation_angle_recovers_known_rotation(points, angle):
    moved = rotate(points, angle, axis=(1.0, 2.0, 3.0), shift=(0.05, -0.02, 0.1))
    value = object_rotation_angle(moved, points)
    assert value.item() == pytest.approx(angle, abs=ANGLE_ATOL), (
        f"rotation of {len(points)} points by {angle} rad measured as {value.item()}"
    )


def test_object_rotation_angle_ignores_translation():
    value = object_rotation_angle(PLATE + t(0.3, -0.4, 0.2), PLATE)
    assert value.item() == pytest.approx(0.0, abs=ANGLE_ATOL), (
        "a pure translation is not a rotation"
    )


def test_object_rotation_angle_two_points_equals_posture_angle():
    gen = torch.Generator().manual_seed(0)
    points, target = (
        torch.rand(16, 2, 3, generator=gen, dtype=F64),
        torch.rand(16, 2, 3, generator=gen, dtype=F64),
    )
    expected = posture_angle(points[:, 0], points[:, 1], target[:, 0], target[:, 1])
    torch.testing.assert_close(
        object_rotation_angle(points, target), expected, atol=EXACT_ATOL, rtol=0
    )


def test_object_rotation_angle_batched_shape():
    points = PLATE.expand(4, 5, 3, 3)
    assert object_rotation_angle(points, points).shape == (4, 5), "expected [*B] from [*B, N, 3]"


def test_object_rotation_angle_degenerate_points_are_finite():
    collinear = torch.stack([t(0.0, 0.0, 0.0), t(0.1, 0.0, 0.0), t(0.2, 0.0, 0.0)])
    coincident = torch.zeros(3, 3, dtype=F64)
    for name, pts in (("collinear", collinear), ("coincident", coincident)):
        value = object_rotation_angle(pts, PLATE)
        assert torch.isfinite(value).all(), f"{name} grasp points gave {value}"


def test_object_rotation_angle_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"same shape.*\(3, 3\).*\(2, 3\)"):
        object_rotation_angle(PLATE, PLATE[:2])
    with pytest.raises(ValueError, match="at least 2"):
        object_rotation_angle(PLATE[:1], PLATE[:1])


# ---------------------------------------------------------------------------- RS-1, RS-2
def test_rs1_matches_equation_1():
    k1, k2 = 0.3, 0.7
    value = rs1(P, P_TARGET, kappas=(k1, k2))
    expected = t(-D1 - k1 * A, -D2 - k2 * A)
    torch.testing.assert_close(value, expected, atol=EXACT_ATOL, rtol=0)


def test_rs2_matches_equation_2():
    kappa = 1.3
    value = rs2(P, P_TARGET, kappa=kappa)
    expected = t(-D1 - D2, -kappa * A)
    torch.testing.assert_close(value, expected, atol=EXACT_ATOL, rtol=0)


def test_rs2_three_robots_splits_posture_term():
    kappa, angle = 0.8, 0.6
    target = PLATE
    moved = rotate(PLATE, angle, axis=(0.0, 0.0, 1.0), shift=(0.0, 0.0, 0.0))
    d = (moved - target).abs().sum(-1)  # [3], written out: sum over coordinates of |p - p_target|
    value = rs2(moved, target, kappa=kappa)
    expected = torch.stack([-d.sum(), -kappa / 2 * t(angle)[0], -kappa / 2 * t(angle)[0]])
    torch.testing.assert_close(value, expected, atol=ANGLE_ATOL, rtol=0)


def test_rs1_three_robots():
    kappas, angle = (0.1, 0.2, 0.3), 0.4
    moved = rotate(PLATE, angle, axis=(1.0, 0.0, 0.0), shift=(0.01, 0.02, 0.03))
    d = (moved - PLATE).abs().sum(-1)
    expected = -d - t(*kappas) * angle
    torch.testing.assert_close(rs1(moved, PLATE, kappas), expected, atol=ANGLE_ATOL, rtol=0)


def test_rs_batched_shapes():
    p, target = P.expand(4, 5, 2, 3), P_TARGET.expand(4, 5, 2, 3)
    assert rs1(p, target, kappas=(0.1, 0.1)).shape == (4, 5, 2), "rs1 must return [*B, N]"
    assert rs2(p, target, kappa=0.2).shape == (4, 5, 2), "rs2 must return [*B, N]"


@pytest.mark.parametrize("n", [2, 3])
def test_system_reward_of_rs1_and_rs2_coincide(n):
    gen = torch.Generator().manual_seed(n)
    p = torch.rand(32, n, 3, generator=gen, dtype=F64)
    target = torch.rand(32, n, 3, generator=gen, dtype=F64)
    kappa = 0.9
    kappas = torch.rand(n, generator=gen, dtype=F64) + 0.1
    kappas = kappas / kappas.sum() * kappa  # kappa_1 + ... + kappa_N = kappa
    sys1 = system_reward(rs1(p, target, kappas))
    sys2 = system_reward(rs2(p, target, kappa))
    torch.testing.assert_close(sys1, sys2, atol=EXACT_ATOL, rtol=0)
    expected = -(p - target).abs().sum((-1, -2)) - kappa * object_rotation_angle(p, target)
    torch.testing.assert_close(sys1, expected, atol=EXACT_ATOL, rtol=0)


def test_system_reward_sums_agents():
    rewards = torch.tensor([[1.0, -2.0, 0.5], [0.0, 3.0, 4.0]])
    torch.testing.assert_close(system_reward(rewards), torch.tensor([-0.5, 7.0]))


def test_carry_rewards_rs1_defaults_to_equal_kappas():
    value = carry_rewards("rs1", P, P_TARGET, kappa=0.4)
    torch.testing.assert_close(value, t(-D1 - 0.2 * A, -D2 - 0.2 * A), atol=EXACT_ATOL, rtol=0)


def test_carry_rewards_dispatches_rs2():
    torch.testing.assert_close(carry_rewards("rs2", P, P_TARGET, kappa=0.4), rs2(P, P_TARGET, 0.4))


def test_carry_rewards_unknown_structure_raises():
    with pytest.raises(ValueError, match=r"'rs3'.*rs1.*rs2"):
        carry_rewards("rs3", P, P_TARGET, kappa=0.2)


@pytest.mark.parametrize(
    ("kappas", "match"),
    [
        ((0.1,), r"expected 2 kappas"),
        ((0.1, 0.2, 0.3), r"expected 2 kappas"),
        ((0.1, -0.2), r"-0\.2"),
    ],
    ids=["too-few", "too-many", "negative"],
)
def test_rs1_rejects_bad_kappas(kappas, match):
    with pytest.raises(ValueError, match=match):
        rs1(P, P_TARGET, kappas)


@pytest.mark.parametrize("kappa", [0.0, -1.0])
def test_rs2_rejects_nonpositive_kappa(kappa):
    with pytest.raises(ValueError, match=f"kappa must be > 0, got {kappa}"):
        rs2(P, P_TARGET, kappa)
