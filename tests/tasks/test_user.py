"""A user's own task by import path: module and file forms, and clear errors."""

from pathlib import Path

import pytest

from rtc.tasks.obstacle import Obstacle
from rtc.tasks.user import load_task

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "fork_task.py"


def test_module_and_file_forms():
    assert isinstance(load_task("rtc.tasks.obstacle:Obstacle"), Obstacle)  # a class: instantiated
    fork = load_task(f"{EXAMPLE}:Fork")
    assert fork.name == "fork" and fork.obs_dim == 3


def test_factory_and_object_forms(tmp_path):
    path = tmp_path / "mine.py"
    path.write_text(
        "from rtc.tasks.catch import Catch\n"
        "TASK = Catch(max_steps=30)\n"
        "def make():\n    return Catch(max_steps=20)\n"
        "class NotATask:\n    name = 'x'\n"
    )
    assert load_task(f"{path}:TASK").max_steps == 30
    assert load_task(f"{path}:make").max_steps == 20
    with pytest.raises(ValueError, match="lacks obs_dim, action_dim, max_steps, action_noise, reset, step, expert"):
        load_task(f"{path}:NotATask")
    with pytest.raises(ValueError, match="has no attribute 'Missing'"):
        load_task(f"{path}:Missing")


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("Obstacle", "must be 'package.module:Name'"),
        ("no_such_module_xyz:Task", "cannot import task module"),
        ("does/not/exist.py:Task", "does not exist"),
    ],
)
def test_bad_specs(spec, message):
    with pytest.raises(ValueError, match=message):
        load_task(spec)
