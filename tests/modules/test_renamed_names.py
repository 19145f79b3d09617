"""The former GT-RL names still resolve to the renamed objects, each with a DeprecationWarning."""

import importlib

import pytest

import marl_manip.modules as modules
import marl_manip.nash as nash
from marl_manip.modules import joint_q

RENAMED = [
    (modules, "JointActionQNet", modules.JointQNet, "marl_manip.modules.JointQNet"),
    (modules, "EquilibriumPolicy", modules.NashPolicy, "marl_manip.modules.NashPolicy"),
    (
        modules,
        "PolymatrixPolicy",
        modules.PairwiseNashPolicy,
        "marl_manip.modules.PairwiseNashPolicy",
    ),
    (modules, "expected_payoffs", nash.expected_payoffs, "marl_manip.nash.expected_payoffs"),
    (modules, "solve_stage_games", nash.solve_stage_games, "marl_manip.nash.solve_stage_games"),
    (joint_q, "JointActionQNet", modules.JointQNet, "marl_manip.modules.joint_q.JointQNet"),
]


@pytest.mark.parametrize(("module", "old", "new", "new_name"), RENAMED)
def test_former_name_resolves_to_the_new_object_with_a_warning(module, old, new, new_name):
    with pytest.warns(DeprecationWarning, match=rf"{module.__name__}\.{old} is deprecated; use "):
        assert getattr(module, old) is new
    with pytest.warns(DeprecationWarning, match=new_name.replace(".", r"\.") + "$"):
        getattr(module, old)


def test_former_name_imports_with_from_syntax():
    with pytest.warns(DeprecationWarning, match="use marl_manip.modules.NashPolicy"):
        from marl_manip.modules import EquilibriumPolicy
    assert EquilibriumPolicy is modules.NashPolicy


def test_unknown_name_is_still_an_attribute_error():
    module = importlib.import_module("marl_manip.modules")
    with pytest.raises(AttributeError, match="'marl_manip.modules' has no attribute 'NoSuchNet'"):
        module.NoSuchNet  # noqa: B018
