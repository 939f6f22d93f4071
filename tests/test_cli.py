"""The command line as a user runs it: listings, pictures, and one-line errors. The listing,
the help and one refusal go through ``python -m anyview`` itself; the rest run the same
``main`` in this process (tests/cli_inprocess.py)."""

import subprocess
import sys

import cv2
import pytest
from cli_inprocess import anyview

ANYVIEW = [sys.executable, "-m", "anyview"]


def run(*args):
    return subprocess.run([*ANYVIEW, *args], capture_output=True, text=True, timeout=300)


def test_tasks_lists_names_and_descriptions():
    r = run("tasks")
    assert r.returncode == 0
    lines = r.stdout.strip().splitlines()
    assert any(line.split()[0] == "lift_cube" and len(line.split()) > 2 for line in lines)


def test_unknown_task_is_one_clear_line():
    r = run("gallery", "--task", "nope", "--out", "x.png")
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "unknown task 'nope'" in err[0] and "lift_cube" in err[0]


def test_unknown_view_space_lists_the_valid_ones(tmp_path):
    out = tmp_path / "g.png"
    r = anyview("gallery", "--task", "lift_cube", "--view-space", "y9", "--out", str(out))
    assert r.returncode == 2 and "valid view spaces: default, fixed, paper" in r.stderr
    assert not out.exists()


def test_gallery_writes_a_grid(tmp_path):
    out = tmp_path / "g.png"
    r = anyview("gallery", "--task", "lift_cube", "--out", str(out), "--n", "3", "--cols", "2", "--image-size", "48", "--scale", "1")
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out))
    assert img.shape == (2 * 50, 2 * 50, 3)  # 2x2 tiles of 48 px with a 1 px border each
    assert img[:50, :50].std() > 10  # a real picture, not a blank tile


def test_help_explains_every_flag():
    r = run("gallery", "--help")
    assert r.returncode == 0
    for flag in ("--task", "--out", "--view-space", "--n", "--cols", "--seed", "--image-size", "--scale", "--no-axes"):
        assert flag in r.stdout


@pytest.mark.slow  # every task built and rendered through the CLI (~10 s): make test-slow, and CI, run it
def test_gallery_of_all_tasks_has_a_row_per_task(tmp_path):
    from anyview.sim.tasks import task_names

    out = tmp_path / "all.png"
    r = anyview("gallery", "--task", "all", "--out", str(out), "--cols", "1", "--image-size", "32", "--scale", "1")
    assert r.returncode == 0, r.stderr
    rows = len([t for t in task_names() if t != "lift_cube"])
    assert cv2.imread(str(out)).shape == (rows * 34, 34, 3)


def test_every_subcommands_help_formats_cleanly():
    """argparse %-formats a flag's help but prints a description as written: a "%%" there reached
    the user as "95%%" (eval, plot-views)."""
    import argparse

    from anyview.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert len(sub.choices) >= 10
    for name, parser in sub.choices.items():
        text = parser.format_help()
        assert "%%" not in text and "%(" not in text, name
