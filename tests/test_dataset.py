"""The zarr dataset: identical for any number of workers, crash-safe with --resume, validated on
open, and its stored calibration agrees with its stored images."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr
from cli_inprocess import anyview

from anyview import geometry as geo
from anyview.data.generate import generate
from anyview.data.store import DATA, META, SCHEMA_VERSION, StoreError, open_store

ARRAYS = [f"data/{k}" for k in DATA] + [f"meta/{k}" for k in META] + ["meta/episode_ends"]


def arrays(path):
    root = zarr.open_group(str(path), mode="r")
    return {k: root[k][:] for k in ARRAYS}


def assert_same_store(a, b):
    ra, rb = arrays(a), arrays(b)
    for k in ARRAYS:
        assert ra[k].dtype == rb[k].dtype and np.array_equal(ra[k], rb[k]), k


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "one.zarr"
    generate("lift_cube", 3, path, image_size=48, workers=1, progress=False)
    return path


def test_layout_and_summary(store):
    root = open_store(store)
    ends = root["meta/episode_ends"][:]
    assert len(ends) == 3 and np.all(np.diff(ends) > 0)
    assert root["data/rgb"].shape == (ends[-1], 48, 48, 3) and root["data/rgb"].dtype == np.uint8
    assert root["data/depth"].dtype == np.uint16 and root["data/action"].shape == (ends[-1], 9)
    assert root["meta/extrinsics"].shape == (3, 4, 4) and list(root["meta/seed"][:]) == [0, 1, 2]
    assert root.attrs["schema_version"] == SCHEMA_VERSION and root.attrs["task"] == "lift_cube"
    np.testing.assert_allclose(geo.calib_to_pose(root["meta/calib"][0]), root["meta/extrinsics"][0], atol=1e-5)


@pytest.mark.slow  # a store generated again by two worker processes (~15 s): make test-slow, and CI, run it
def test_two_workers_write_the_same_bytes(store, tmp_path):
    other = tmp_path / "two.zarr"
    generate("lift_cube", 3, other, image_size=48, workers=2, progress=False)
    assert_same_store(store, other)


def test_stored_calibration_matches_stored_images(store):
    """The stored tool point, projected with the stored calibration, lands inside the image
    and on the gripper: a pixel within 2 px of it (the point itself lies between the
    fingers) has the tool point's depth, in most frames (the arm may hide it)."""
    root = open_store(store)
    ends = np.concatenate([[0], root["meta/episode_ends"][:]])
    inside = agree = total = 0
    for e in range(len(ends) - 1):
        ext, intr = root["meta/extrinsics"][e], root["meta/intrinsics"][e]
        for i in range(ends[e], ends[e + 1]):
            uv, z = geo.project_base_points(root["data/state"][i, :3], ext, intr)
            u, v = np.rint(uv).astype(int)
            total += 1
            if 0 <= u < 48 and 0 <= v < 48:
                inside += 1
                patch = root["data/depth"][i, max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3] / 1000.0
                agree += bool(np.any(np.abs(patch - z) < 0.02))
    assert inside == total
    assert agree >= 0.85 * total  # (right calibration: 61/66 here; another episode's: 22/66), f"depth at the projected tool point agrees in {agree}/{total} frames"


@pytest.mark.slow  # a real generate process killed mid-run, resumed with two workers, against a reference (~20 s): make test-slow, and CI, run it
def test_kill_9_then_resume_loses_and_duplicates_nothing(tmp_path):
    path = tmp_path / "killed.zarr"
    cmd = [sys.executable, "-m", "anyview", "generate", "--task", "lift_cube", "--episodes", "5", "--out", str(path), "--image-size", "48", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            if zarr.open_group(str(path), mode="r")["meta/episode_ends"].shape[0] >= 2:
                break
        except Exception:  # noqa: BLE001 (not created yet)
            pass
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    n = zarr.open_group(str(path), mode="r")["meta/episode_ends"].shape[0]
    assert 2 <= n < 5, "the run was not killed mid-way"
    with pytest.raises(StoreError, match="already exists"):
        generate("lift_cube", 5, path, image_size=48, workers=1, progress=False)
    generate("lift_cube", 5, path, image_size=48, workers=2, resume=True, progress=False)
    ref = tmp_path / "ref.zarr"
    generate("lift_cube", 5, ref, image_size=48, workers=1, progress=False)
    assert_same_store(path, ref)


def test_resume_with_other_arguments_is_refused(store):
    with pytest.raises(StoreError, match="image_size"):
        generate("lift_cube", 4, store, image_size=32, workers=1, resume=True, progress=False)


def test_resume_without_a_store_says_how_to_start_one(tmp_path):
    path = tmp_path / "none.zarr"
    with pytest.raises(StoreError, match="nothing to resume.*without --resume"):
        generate("lift_cube", 2, path, image_size=32, workers=1, resume=True, progress=False)
    assert not path.exists()  # the refusal writes nothing


def copy_store(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_nan_is_named(store, tmp_path):
    bad = copy_store(store, tmp_path / "nan.zarr")
    root = zarr.open_group(str(bad), mode="r+")
    root["data/state"][3, 0] = np.nan
    with pytest.raises(StoreError, match="data/state contains NaN"):
        open_store(bad)


def test_other_schema_version_is_refused(store, tmp_path):
    bad = copy_store(store, tmp_path / "v9.zarr")
    zarr.open_group(str(bad), mode="r+").attrs["schema_version"] = 9
    with pytest.raises(StoreError, match="schema version 9.*version 1"):
        open_store(bad)


def test_missing_array_and_wrong_shape_are_named(store, tmp_path):
    bad = copy_store(store, tmp_path / "miss.zarr")
    import shutil

    shutil.rmtree(bad / "meta" / "calib")
    with pytest.raises(StoreError, match="meta/calib"):
        open_store(bad)
    bad2 = copy_store(store, tmp_path / "shape.zarr")
    zarr.open_group(str(bad2), mode="r+").attrs["image_size"] = [32, 32]
    with pytest.raises(StoreError, match="data/rgb has shape"):
        open_store(bad2)


def test_interrupted_tail_says_resume(store, tmp_path):
    bad = copy_store(store, tmp_path / "tail.zarr")
    root = zarr.open_group(str(bad), mode="r+")
    root["data/state"].append(np.zeros((2, 9), np.float32))  # rows written, episode not committed
    with pytest.raises(StoreError, match="--resume"):
        open_store(bad)


def test_not_a_store(tmp_path):
    with pytest.raises(StoreError, match="no such dataset"):
        open_store(tmp_path / "nope.zarr")
    (tmp_path / "junk.zarr").write_text("junk")
    with pytest.raises(StoreError):
        open_store(tmp_path / "junk.zarr")


def test_cli_generate_info_view(tmp_path, store):
    r = anyview("info", str(store))
    assert r.returncode == 0 and "3 episodes" in r.stdout and "data/rgb" in r.stdout
    for name in ("ep.gif", "ep.mp4", "grid.png"):
        r = anyview("view", str(store), "--episode", "1", "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr
        assert (tmp_path / name).stat().st_size > 1000
    r = anyview("view", str(store), "--episode", "7", "--out", str(tmp_path / "x.gif"))
    assert r.returncode == 2 and "out of range" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = anyview("generate", "--task", "nope", "--episodes", "1", "--out", str(tmp_path / "n.zarr"))
    assert r.returncode == 2 and "unknown task" in r.stderr and not (tmp_path / "n.zarr").exists()
    r = anyview("info", str(tmp_path / "absent.zarr"))
    assert r.returncode == 2 and "no such dataset" in r.stderr


@pytest.mark.slow  # two shards generated and merged (~10 s): make test-slow, and CI, run it
def test_shards_merge_into_the_unsharded_store(store, tmp_path):
    shards = []
    for i in range(2):
        p = tmp_path / f"s{i}.zarr"
        generate("lift_cube", 3, p, image_size=48, workers=1, shard=(i, 2), progress=False)
        shards.append(p)
    from anyview.data.merge import merge

    merge(shards, tmp_path / "merged.zarr", 3, progress=False)
    assert_same_store(store, tmp_path / "merged.zarr")
    with pytest.raises(StoreError, match="shards 0..1"):
        merge(shards[:1], tmp_path / "half.zarr", 3, progress=False)


def test_idle_frames_are_repeats_within_an_episode():
    from anyview.data.dataset import idle_frames

    a = np.array([[0.0], [1.0], [1.0], [1.0], [2.0], [2.0], [2.0]], np.float32)
    # Episodes [0, 4) and [4, 7): frame 4 repeats frame 3's action but starts an episode.
    assert idle_frames(a, np.array([0, 4]), np.array([4, 7])).tolist() == [0, 0, 1, 1, 0, 1, 1]


def test_drop_idle_leaves_out_the_waits_and_keeps_episodes_apart(store):
    from anyview.data.dataset import FreeViewDataset, idle_frames

    root = open_store(store)
    ends = root["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    idle = idle_frames(root["data/action"][:], starts, ends)
    assert idle.sum() > 0  # the scripted expert does hold still (lift_cube's grasp)
    full = FreeViewDataset(store, episodes=[1, 2], n_obs=2, horizon=4)
    lean = FreeViewDataset(store, episodes=[1, 2], n_obs=2, horizon=4, drop_idle=True)
    kept = [int((idle[s:e] == 0).sum()) for s, e in zip(starts[1:], ends[1:])]
    assert (lean.ep_end - lean.ep_start).tolist() == kept and len(lean) == sum(kept) < len(full)
    # What is left is the episodes' own frames in order, none of them a repeat of the one before.
    rows = np.concatenate([np.arange(s, e)[idle[s:e] == 0] for s, e in zip(starts[1:], ends[1:])])
    assert np.array_equal(lean.action, root["data/action"][:][rows])
    within = np.ones(len(lean), bool)
    within[lean.ep_start] = False
    assert (np.abs(np.diff(lean.action, axis=0)).max(1)[within[1:]] > 1e-6).all()
    assert lean[0]["action"].shape == full[0]["action"].shape


def test_the_progress_bar_shows_seeds_as_integers():
    import io

    from tqdm import tqdm

    from anyview.data.generate import progress_note

    bar = tqdm(total=3, file=io.StringIO())
    bar.set_postfix_str(progress_note(5_000_000, 1))
    assert "seed=5000000, failed=1" in str(bar) and "e+" not in str(bar)
    bar.close()
