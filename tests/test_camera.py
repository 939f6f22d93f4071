"""View spaces: sampling stays in its boxes, follows volume, is seeded; bad spaces are refused."""

import numpy as np
import pytest

from anyview import geometry as geo
from anyview.errors import BadConfigError
from anyview.sim.camera import Box, ViewSpace


def two_box_space():
    # like pull_drawer's |y| 3-5: two boxes, the second three times the volume of the first
    return ViewSpace(
        "sides",
        (Box((0.0, -5.0, 1.5), (1.0, -4.0, 2.5)), Box((0.0, 3.0, 1.5), (1.0, 4.5, 3.5))),
        target=(0.5, 0.0, 0.0),
        target_jitter=(0.1, 0.1, 0.0),
        fovy=(30.0, 40.0),
    )


def test_samples_lie_in_the_boxes_and_follow_volume():
    vs = two_box_space()
    rng = np.random.default_rng(0)
    cams = [vs.sample(rng, 64, 48) for _ in range(2000)]
    in_first = np.array([vs.boxes[0].contains(c.position) for c in cams])
    in_second = np.array([vs.boxes[1].contains(c.position) for c in cams])
    assert np.all(in_first ^ in_second)
    assert in_second.mean() == pytest.approx(0.75, abs=0.03)
    targets = np.array([c.target for c in cams])
    assert np.all(np.abs(targets - [0.5, 0.0, 0.0]) <= [0.1 + 1e-12, 0.1 + 1e-12, 1e-12])
    fovy = np.array([c.fovy for c in cams])
    assert fovy.min() >= 30.0 and fovy.max() <= 40.0


def test_sampling_is_seeded():
    vs = two_box_space()
    a = vs.sample(np.random.default_rng(7), 96, 96)
    b = vs.sample(np.random.default_rng(7), 96, 96)
    np.testing.assert_array_equal(a.calib, b.calib)
    c = vs.sample(np.random.default_rng(8), 96, 96)
    assert not np.allclose(a.calib, c.calib)


def test_camera_calibration_is_consistent():
    cam = two_box_space().sample(np.random.default_rng(3), 80, 60)
    np.testing.assert_allclose(geo.calib_to_pose(cam.calib), cam.extrinsics, atol=1e-12)
    np.testing.assert_allclose(cam.extrinsics @ cam.base_from_cam, np.eye(4), atol=1e-12)
    uv, z = cam.project(cam.target)
    np.testing.assert_allclose(uv, [39.5, 29.5], atol=1e-9)  # the target is at the image centre
    assert z > 0


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(boxes=()),
        dict(fovy=(60.0, 40.0)),
        dict(fovy=(0.0, 40.0)),
        dict(target_jitter=(-0.1, 0.0, 0.0)),
    ],
)
def test_bad_view_spaces_are_refused(kwargs):
    base = dict(name="bad", boxes=(Box((1, -1, 1), (2, 1, 2)),), target=(0.5, 0, 0))
    base.update(kwargs)
    with pytest.raises(BadConfigError):
        ViewSpace(**base)


def test_bad_box_is_refused():
    with pytest.raises(BadConfigError):
        Box((1.0, 0.0, 0.0), (0.0, 1.0, 1.0))


def test_wide_space_spans_its_ranges_around_every_workspace():
    from anyview.sim.camera import Shell
    from anyview.sim.tasks import TASKS

    for name, cls in TASKS.items():
        task = cls()
        vs = task.spaces()["wide"]
        vs.validate(task.workspace)  # every extreme camera sees the workspace centre
        rng = np.random.default_rng(1)
        cams = [vs.sample(rng, 64, 64) for _ in range(500)]
        rel = np.array([c.position for c in cams]) - task.workspace.center
        dist = np.linalg.norm(rel, axis=1)
        az = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
        el = np.degrees(np.arcsin(rel[:, 2] / dist))
        fovy = np.array([c.fovy for c in cams])
        assert 0.7 - 1e-9 <= dist.min() and dist.max() <= 2.5 + 1e-9, name
        assert -120 - 1e-9 <= az.min() < -100 and 100 < az.max() <= 120 + 1e-9, name  # beside it, never behind
        assert 10 - 1e-9 <= el.min() < 15 and 70 < el.max() <= 75 + 1e-9, name
        assert 20 <= fovy.min() < 25 and 55 < fovy.max() <= 60, name
        # aimed near the workspace: the optical axis passes within the jitter of its centre
        offs = np.array([c.target for c in cams]) - task.workspace.center
        assert np.all(np.abs(offs) <= np.asarray(vs.target_jitter) + 1e-12), name
    with pytest.raises(BadConfigError, match="shell"):
        Shell(around=(0, 0, 0), azimuth=(10, -10), elevation=(0, 10), distance=(1, 2))


def test_the_other_spaces_are_unchanged_by_wide():
    # `wide` is added beside the task's own spaces; those keep their boxes (the generation
    # tests pin their cameras bit for bit)
    from anyview.sim.tasks import TASKS

    spaces = TASKS["pick_cube"]().spaces()
    assert set(spaces) >= {"default", "paper", "fixed", "wide", "y0.5", "y1", "y2"}
    assert all(type(r).__name__ == "Box" for n, vs in spaces.items() if n != "wide" for r in vs.boxes)


def test_a_space_with_a_region_it_must_see_draws_only_cameras_that_see_it():
    from dataclasses import replace

    from anyview.sim.camera import Shell

    region = Box((0.4, -0.2, -0.1), (0.7, 0.2, 0.1))
    free = ViewSpace(
        name="free", boxes=(Shell(around=(0.55, 0, 0), azimuth=(-120, 120), elevation=(10, 75), distance=(0.7, 2.5)),),
        target=(0.55, 0, 0), target_jitter=(0.02, 0.02, 0.02), fovy=(20.0, 60.0),
    )  # fmt: skip
    framed = replace(free, must_see=region)
    kept = same = 0
    for seed in range(200):
        a = free.sample(np.random.default_rng(seed), 64, 64)
        b = framed.sample(np.random.default_rng(seed), 64, 64)
        assert b.sees(region)
        if a.sees(region):  # a first draw that sees it is kept: the same camera, bit for bit
            kept += 1
            same += np.array_equal(a.position, b.position) and a.fovy == b.fovy
    assert 0 < kept == same < 200  # some draws are redrawn, every other one is unchanged
    # sees() is the projection's: a corner pushed out of the image fails it
    cam = framed.sample(np.random.default_rng(0), 64, 64)
    far = Box(region.lo, (region.hi[0] + 5.0, region.hi[1], region.hi[2]))
    assert not cam.sees(far)
    with pytest.raises(BadConfigError, match="none of 1000 cameras"):
        replace(free, must_see=Box((-5, -5, -5), (5, 5, 5))).sample(np.random.default_rng(0), 64, 64)


@pytest.mark.parametrize("task", ["insert_stick", "classify_fruits", "plan_path"])
def test_the_wide_region_holds_the_expert_over_a_whole_episode(task):
    # The region `wide` must see was measured on episodes 0-59; an episode outside them stays in it,
    # so every `wide` camera keeps the gripper and the task objects in frame throughout.
    from framing import keypoint_tracks

    from anyview.sim.tasks import make_task

    region = make_task(task).wide_must_see
    [(_, track, names)] = keypoint_tracks(task, 1, first_seed=1000)
    for step, points in enumerate(track):
        for name, p in zip(names, points):
            assert region.contains(p), (step, name, p)
