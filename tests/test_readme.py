"""Every Python snippet of README.md runs as written (TorchRL-style doc test: extracted, then
executed in a fresh namespace)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

README = Path(__file__).resolve().parents[1] / "README.md"
SNIPPETS = re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.M | re.S)


def test_the_readme_has_its_snippets():
    assert len(SNIPPETS) >= 3 and any("QValueModule(" in s for s in SNIPPETS), SNIPPETS


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_readme_snippet_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # whatever a snippet writes stays out of the repository
    torch.manual_seed(0)
    namespace: dict = {}
    exec(compile(SNIPPETS[index], f"README.md snippet {index}", "exec"), namespace)
    if "QValueModule(" in SNIPPETS[index]:  # DA-RL: the greedy action per agent, a trained Q
        data, qnet = namespace["data"], namespace["qnet"]
        n_agents = namespace["env"].n_agents
        assert data["agents", "action"].shape == (80, n_agents), data["agents", "action"].shape
        assert data["agents", "chosen_action_value"].shape == (80, n_agents, 1)
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in qnet.parameters())
