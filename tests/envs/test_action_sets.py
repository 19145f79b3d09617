"""Tests of marl_manip.envs.action_sets.increment_table: the direction table behind every action."""

from __future__ import annotations

import itertools

import pytest
import torch

from marl_manip.envs.action_sets import ACTION_SETS, increment_table


@pytest.mark.parametrize("num_joints", [1, 3, 7])
def test_single_joint_table(num_joints):
    table = increment_table("single_joint", num_joints)
    assert table.shape == (2 * num_joints + 1, num_joints), "single_joint must have 2J + 1 actions"
    assert table.dtype == torch.float64
    assert (table[0] == 0).all(), "action 0 must be the no-op"
    for j in range(num_joints):
        plus, minus = (
            torch.zeros(num_joints, dtype=torch.float64),
            torch.zeros(num_joints, dtype=torch.float64),
        )
        plus[j], minus[j] = 1.0, -1.0
        assert torch.equal(table[1 + 2 * j], plus), (
            f"action {1 + 2 * j} must be +1 on joint {j} only"
        )
        assert torch.equal(table[2 + 2 * j], minus), (
            f"action {2 + 2 * j} must be -1 on joint {j} only"
        )


def test_factored_table_is_every_combination_in_product_order():
    joints = (0, 2)
    table = increment_table("factored", 3, joints=joints)
    assert table.shape == (9, 3), "factored over 2 joints must have 3^2 actions"
    assert (table[0] == 0).all(), "action 0 must be the no-op"
    assert (table[:, 1] == 0).all(), "joint 1 is not in the subset and must never move"
    # Base-3 digits, most significant first (itertools.product order), digit 0/1/2 -> 0/+1/-1.
    direction = {0: 0.0, 1: 1.0, 2: -1.0}
    for index in range(9):
        hi, lo = divmod(index, 3)
        assert table[index, 0].item() == direction[hi], f"action {index}, joint 0"
        assert table[index, 2].item() == direction[lo], f"action {index}, joint 2"


def test_factored_default_uses_all_joints():
    table = increment_table("factored", 3)
    assert table.shape == (27, 3), "factored over all 3 joints must have 27 actions"
    rows = {tuple(r) for r in table.tolist()}
    assert rows == set(itertools.product((-1.0, 0.0, 1.0), repeat=3)), "not every combination once"


@pytest.mark.parametrize(
    ("kind", "num_joints", "joints", "match"),
    [
        ("diagonal", 3, None, r"unknown action set 'diagonal'"),
        ("single_joint", 0, None, r"num_joints must be >= 1, got 0"),
        ("single_joint", 3, (0,), r"only applies to actions='factored'"),
        ("factored", 3, (0, 3), r"\[0, 3\).*\[0, 3\]"),
        ("factored", 3, (1, 1), r"distinct.*\[1, 1\]"),
        ("factored", 3, (), r"distinct"),
        ("factored", 3, (-1,), r"\[-1\]"),
    ],
    ids=[
        "unknown-kind",
        "no-joints",
        "subset-on-single",
        "out-of-range",
        "repeated",
        "empty",
        "negative",
    ],
)
def test_increment_table_rejects_bad_input(kind, num_joints, joints, match):
    with pytest.raises(ValueError, match=match):
        increment_table(kind, num_joints, joints)


def test_action_sets_names():
    assert ACTION_SETS == ("single_joint", "factored")
