"""The drivers shipped in ``pretrained/``: each loads as a student and has a card with its command and races."""

from pathlib import Path

import pytest
import torch

from racer.models.student import Student

PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained"
SHIPPED = sorted(PRETRAINED.glob("*.pt"))


def test_the_shipped_drivers_fit_the_budget():
    assert {p.name for p in SHIPPED} >= {"corkscrew.pt", "generalist.pt", "traffic.pt", "traffic_finetune.pt"}
    assert sum(p.stat().st_size for p in PRETRAINED.iterdir()) < 20 * 2**20


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_each_driver_loads_and_has_a_card(path):
    student = Student.load(path)
    action = student(torch.zeros(student.obs_dim))
    assert action.shape == (2,) and torch.isfinite(action).all() and action.abs().max() <= 1
    card = path.with_name(path.name + ".md").read_text()
    assert card.startswith(f"# pretrained/{path.name}\n")
    assert "python -m racer." in card and "| --- |" in card  # the command that made it and a table of its races
