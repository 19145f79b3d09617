"""Every Python snippet of README.md runs as written (TorchRL-style doc test: extracted, then
executed in a fresh namespace), and its concept map points at files and names that exist."""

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


def _concept_map() -> list[list[str]]:
    section = README.read_text().split("## Concept map", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in row.strip("|").split(" | ")] for row in rows[2:]]


def test_the_concept_map_names_files_and_names_that_exist():
    """Each row of the README's concept map: its files exist (a bare name is in the directory of
    the path before it, ``envs/x.py`` is under ``marl_manip/``) and each name it gives appears in
    one of them."""
    rows = _concept_map()
    assert len(rows) >= 10, rows
    root = README.parent
    for term, _key, names, files in rows:
        paths = []
        for name in re.findall(r"`([\w/.]+\.py)`", files):
            if "/" in name:
                path = root / name if name.startswith("marl_manip/") else root / "marl_manip" / name
            else:
                path = paths[-1].parent / name
            assert path.is_file(), f"concept map row {term!r}: {name} is not a file ({path})"
            paths.append(path)
        text = "".join(p.read_text() for p in paths)
        for name in re.findall(r"`([A-Za-z_]\w*)`", names):
            assert re.search(rf"\b{name}\b", text), (
                f"concept map row {term!r}: no {name} in {files}"
            )
