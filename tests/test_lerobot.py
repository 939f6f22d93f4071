"""LeRobot interoperability (issue 18): `anyview export --format lerobot` writes the LeRobotDataset
v3.0 layout that LeRobot 0.4.x reads (checked here file by file with pyarrow, and, where
`make lerobot-env` built .venv-lerobot, by LeRobot itself), `anyview import --format lerobot`
gives the store back (RGB within the codec's error, everything else bit-identical), and every
bad input is one line that leaves nothing behind."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from store_cache import generate as cached_generate

from anyview.data import lerobot_format as lf
from anyview.data.generate import generate
from anyview.data.lerobot_export import export_lerobot, task_description
from anyview.data.lerobot_import import NEEDS_CALIBRATION, NEEDS_CANONICAL, NEEDS_DEPTH, import_lerobot
from anyview.data.lerobot_video import VideoCodec
from anyview.data.store import open_store
from anyview.errors import AnyviewError

ANYVIEW = [sys.executable, "-m", "anyview"]
REPO = Path(__file__).resolve().parents[1]
CAM = lf.CAMERA
ARRAYS = ["data/depth", "data/state", "data/action", "data/object_state", "meta/episode_ends", "meta/calib",
          "meta/extrinsics", "meta/intrinsics", "meta/seed", "meta/success"]  # fmt: skip


def cli(*args):
    return subprocess.run([*ANYVIEW, *map(str, args)], capture_output=True, text=True, timeout=300, check=False)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("lr") / "s.zarr"
    cached_generate("pick_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


@pytest.fixture(scope="module")
def exported(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("lr") / "ds"
    return out, export_lerobot(store, out, repo_id="anyview/test", progress=False)


@pytest.fixture(scope="module")
def rolled(store, tmp_path_factory):
    """An export whose size limits are bytes, not MB: every file holds about one episode."""
    from anyview.data import lerobot_export

    out = tmp_path_factory.mktemp("lr") / "rolled"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(lerobot_export, "MB", 1)
        return out, export_lerobot(store, out, repo_id="anyview/test", progress=False)


# ---------------------------------------------------------------- the files, against the v3.0 schema


def test_files_lie_where_lerobot_looks(exported):
    out, _ = exported
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == sorted([
        "README.md", "data/chunk-000/file-000.parquet", "meta/anyview.json", "meta/episodes/chunk-000/file-000.parquet",
        "meta/info.json", "meta/stats.json", "meta/tasks.parquet", f"videos/observation.images.{CAM}/chunk-000/file-000.mp4",
    ])  # fmt: skip
    assert not list(out.parent.glob(".ds.exporting-*"))


def test_info_json_is_v30(exported, store):
    out, _ = exported
    info = json.loads((out / "meta/info.json").read_text())
    root = open_store(store)
    n, e = root["data/state"].shape[0], root["meta/seed"].shape[0]
    # The keys and path templates exactly as LeRobot 0.4's create_empty_dataset_info writes them.
    assert list(info) == ["codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
                          "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
                          "features"]  # fmt: skip
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and isinstance(info["fps"], int)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (e, n, 1)
    assert info["splits"] == {"train": f"0:{e}"} and info["chunks_size"] == 1000
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    shapes = {k: (v["dtype"], v["shape"]) for k, v in f.items()}
    assert shapes == {
        f"observation.images.{CAM}": ("video", [32, 32, 3]), f"observation.depth.{CAM}": ("uint16", [32, 32]),
        "observation.state": ("float32", [9]), "action": ("float32", [9]),
        f"camera.{CAM}.calib": ("float32", [7]), f"camera.{CAM}.extrinsics": ("float32", [4, 4]),
        f"camera.{CAM}.intrinsics": ("float32", [4]), "sim.object_state": ("float32", [7]),
        "timestamp": ("float32", [1]), "frame_index": ("int64", [1]), "episode_index": ("int64", [1]),
        "index": ("int64", [1]), "task_index": ("int64", [1]),
    }  # fmt: skip
    assert list(f)[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    assert f["observation.state"]["names"] == [
        "eef_x",
        "eef_y",
        "eef_z",
        "q_w",
        "q_x",
        "q_y",
        "q_z",
        "g_left",
        "g_right",
    ]
    assert f[f"observation.images.{CAM}"]["names"] == ["height", "width", "channels"]
    video = f[f"observation.images.{CAM}"]["info"]
    assert video == {"video.height": 32, "video.width": 32, "video.codec": "av1", "video.pix_fmt": "yuv420p",
                     "video.is_depth_map": False, "video.fps": 10, "video.channels": 3, "has_audio": False}  # fmt: skip
    # Calibration is no observation: LeRobot policies take every observation.* feature as input.
    assert not any(k.startswith("observation.") for k in f if k.startswith(("camera.", "sim.")))


def test_data_parquet_has_the_columns_datasets_casts_to(exported, store):
    out, _ = exported
    t = pq.read_table(out / "data/chunk-000/file-000.parquet")
    info = json.loads((out / "meta/info.json").read_text())
    assert t.column_names == [k for k, v in info["features"].items() if v["dtype"] != "video"]
    s = t.schema
    assert s.field("observation.state").type == pa.list_(pa.float32(), 9)
    assert s.field("timestamp").type == pa.float32() and s.field("index").type == pa.int64()
    depth = s.field(f"observation.depth.{CAM}")
    assert depth.type == pa.list_(pa.list_(pa.uint16()))
    assert depth.metadata[b"ARROW:extension:name"] == b"datasets.features.features.Array2DExtensionType"
    assert json.loads(depth.metadata[b"ARROW:extension:metadata"]) == [[32, 32], "uint16"]
    hf = json.loads(s.metadata[b"huggingface"])["info"]["features"]
    assert hf[f"observation.depth.{CAM}"] == {"shape": [32, 32], "dtype": "uint16", "_type": "Array2D"}
    assert hf["action"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 9, "_type": "List"}
    root = open_store(store)
    n = root["data/state"].shape[0]
    np.testing.assert_array_equal(t.column("index").to_numpy(), np.arange(n))
    np.testing.assert_array_equal(
        lf.from_arrow(t.column(f"observation.depth.{CAM}"), (32, 32), np.uint16), root["data/depth"][:]
    )
    np.testing.assert_array_equal(lf.from_arrow(t.column("observation.state"), (9,), np.float32), root["data/state"][:])
    ends = root["meta/episode_ends"][:]
    ep = t.column("episode_index").to_numpy()
    np.testing.assert_array_equal(np.bincount(ep), np.diff(np.concatenate([[0], ends])))
    fi, ts = t.column("frame_index").to_numpy(), t.column("timestamp").to_numpy()
    starts = np.concatenate([[0], ends[:-1]])
    np.testing.assert_array_equal(fi, np.arange(n) - starts[ep])
    np.testing.assert_array_equal(ts, (fi / 10).astype(np.float32))


def test_episodes_parquet_locates_every_episode_and_keeps_its_calibration(exported, store):
    out, _ = exported
    root = open_store(store)
    ends = root["meta/episode_ends"][:]
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["episode_index"] for r in eps] == [0, 1, 2]
    key = f"observation.images.{CAM}"
    start = 0
    for e, r in enumerate(eps):
        assert (r["dataset_from_index"], r["dataset_to_index"], r["length"]) == (start, ends[e], ends[e] - start)
        assert (
            r["data/chunk_index"],
            r["data/file_index"],
            r[f"videos/{key}/chunk_index"],
            r[f"videos/{key}/file_index"],
        ) == (0, 0, 0, 0)
        # One MP4 for the episodes one after another: each starts where the one before ended.
        assert r[f"videos/{key}/from_timestamp"] == pytest.approx(start / 10) and r[
            f"videos/{key}/to_timestamp"
        ] == pytest.approx(ends[e] / 10)
        assert r["tasks"] == [task_description("pick_cube")]
        for what in ("calib", "extrinsics", "intrinsics"):
            np.testing.assert_array_equal(np.asarray(r[f"camera/{CAM}/{what}"], np.float32), root[f"meta/{what}"][e])
        assert r["anyview/seed"] == root["meta/seed"][e] and r["anyview/success"] == bool(root["meta/success"][e])
        assert r["stats/observation.state/count"] == [ends[e] - start]
        assert (r["meta/episodes/chunk_index"], r["meta/episodes/file_index"]) == (0, 0)
        start = ends[e]
    # Per frame too, outside observation.*: the same values on every frame of the episode.
    t = pq.read_table(out / "data/chunk-000/file-000.parquet")
    ext = lf.from_arrow(t.column(f"camera.{CAM}.extrinsics"), (4, 4), np.float32)
    np.testing.assert_array_equal(ext, root["meta/extrinsics"][:][t.column("episode_index").to_numpy()])


def test_tasks_parquet_is_lerobots_dataframe(exported):
    out, _ = exported
    t = pq.read_table(out / "meta/tasks.parquet")
    assert json.loads(t.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert t.to_pylist() == [{"task_index": 0, "__index_level_0__": task_description("pick_cube")}]
    assert task_description("pick_cube").startswith("pick up a cube")


def test_stats_json_has_lerobots_shapes_and_the_stores_numbers(exported, store):
    out, _ = exported
    stats = json.loads((out / "meta/stats.json").read_text())
    info = json.loads((out / "meta/info.json").read_text())
    root = open_store(store)
    n = root["data/state"].shape[0]
    assert set(stats) == set(info["features"])
    for key, s in stats.items():
        assert set(s) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}, key
        assert s["count"] == [n], key
    img = stats[f"observation.images.{CAM}"]
    assert np.shape(img["mean"]) == (3, 1, 1) and 0 < np.min(img["mean"]) and np.max(img["max"]) <= 1
    np.testing.assert_allclose(np.ravel(img["mean"]), root["data/rgb"][:].reshape(-1, 3).mean(0) / 255, rtol=1e-9)
    assert np.shape(stats[f"observation.depth.{CAM}"]["mean"]) == (32,)  # LeRobot: reduced over all but the last axis
    st = stats["observation.state"]
    state = root["data/state"][:].astype(np.float64)
    np.testing.assert_allclose(st["mean"], state.mean(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(st["std"], state.std(0), rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(np.float32(st["min"]), state.min(0).astype(np.float32))
    assert stats["index"]["max"] == [n - 1] and stats["episode_index"]["max"] == [2]


def test_files_roll_over_and_episodes_point_into_them(rolled, store, tmp_path):
    out, _ = rolled
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*.parquet") if "meta/episodes" not in str(p))
    assert files == [f"data/chunk-000/file-00{i}.parquet" for i in range(3)] + ["meta/tasks.parquet"]
    assert len(list(out.glob("meta/episodes/chunk-000/file-*.parquet"))) == 3
    videos = sorted(out.glob(f"videos/observation.images.{CAM}/chunk-000/file-*.mp4"))
    assert len(videos) >= 2  # the encoder holds back a few frames, so the first file may take two episodes
    key = f"observation.images.{CAM}"
    rows = [r for p in sorted(out.glob("meta/episodes/*/*.parquet")) for r in pq.read_table(p).to_pylist()]
    for r in rows:
        e = r["episode_index"]
        data = pq.read_table(out / f"data/chunk-000/file-{r['data/file_index']:03d}.parquet")
        assert set(data.column("episode_index").to_pylist()) == {e}
        assert r["meta/episodes/file_index"] == e
        video = out / f"videos/{key}/chunk-000/file-{r[f'videos/{key}/file_index']:03d}.mp4"
        assert video.exists() and r[f"videos/{key}/from_timestamp"] >= 0
    firsts = [r for r in rows if r[f"videos/{key}/from_timestamp"] == 0]
    assert len(firsts) == len(videos)  # every file starts with an episode at 0 s
    back = tmp_path / "back.zarr"
    import_lerobot(out, back, progress=False)
    for k in ARRAYS:
        np.testing.assert_array_equal(open_store(back)[k][:], open_store(store)[k][:], err_msg=k)


# ---------------------------------------------------------------- the round trip


def test_round_trip_gives_the_store_back(exported, store, tmp_path):
    out, summary = exported
    back = tmp_path / "back.zarr"
    r = import_lerobot(out, back, progress=False)
    a, b = open_store(store), open_store(back)
    assert (r["episodes"], r["camera"], r["calibration"], r["depth"]) == (3, CAM, "episodes", True)
    for key in ARRAYS:
        assert b[key].dtype == a[key].dtype, key
        np.testing.assert_array_equal(b[key][:], a[key][:], err_msg=key)
    assert {k: v for k, v in b.attrs.items() if k != "lerobot_source"} == dict(a.attrs)
    # The demonstrations' auxiliary target (issue 33) is derived from what came back, identically.
    from anyview.data.dataset import FreeViewDataset

    spec = "next_event+ahead8"
    da, db = FreeViewDataset(store, n_obs=2, demo_target=spec), FreeViewDataset(back, n_obs=2, demo_target=spec)
    np.testing.assert_array_equal(da.demo_base, db.demo_base)
    np.testing.assert_array_equal(da.demo_cam, db.demo_cam)
    # RGB comes back through the codec (AV1, yuv420p, crf 30 as LeRobot): ~33 dB on these 32 px frames.
    p = psnr(b["data/rgb"][:], a["data/rgb"][:])
    assert p > 30 and p == pytest.approx(summary["psnr_db"][CAM], abs=1e-6)


def test_canonical_view_and_full_colour_video_round_trip(tmp_path):
    src = tmp_path / "c.zarr"
    generate("pick_cube", 2, src, image_size=32, workers=1, progress=False, canonical_view=True)
    out = tmp_path / "ds"
    r = export_lerobot(src, out, codec=VideoCodec("h264", "yuv444p", 10), progress=False)
    assert r["cameras"] == [CAM, "canonical"] and min(r["psnr_db"].values()) > 40  # full chroma: ~44 dB
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"]["observation.images.canonical"]["info"]["video.pix_fmt"] == "yuv444p"
    back = tmp_path / "back.zarr"
    import_lerobot(out, back, progress=False)
    a, b = open_store(src), open_store(back)
    for key in [*ARRAYS, "data/canonical_depth", "meta/canonical_extrinsics", "meta/canonical_intrinsics"]:
        np.testing.assert_array_equal(b[key][:], a[key][:], err_msg=key)
    assert b.attrs["canonical_view"] is True
    assert psnr(b["data/canonical_rgb"][:], a["data/canonical_rgb"][:]) > 40


def test_cli_export_and_import(store, tmp_path):
    out, back = tmp_path / "ds", tmp_path / "back.zarr"
    r = cli("export", store, "--out", out, "--repo-id", "me/pick")
    assert r.returncode == 0, r.stderr
    assert "PSNR free_view" in r.stdout and "LeRobotDataset('me/pick'" in r.stdout
    assert json.loads((out / "meta/anyview.json").read_text())["repo_id"] == "me/pick"
    r = cli("import", "--format", "lerobot", out, "--out", back)
    assert r.returncode == 0, r.stderr
    assert "calibration from meta/episodes" in r.stdout
    np.testing.assert_array_equal(open_store(back)["meta/extrinsics"][:], open_store(store)["meta/extrinsics"][:])
    for cmd, flags in (("export", ("--format", "--out", "--repo-id", "--vcodec", "--pix-fmt", "--crf")),
                       ("import", ("--format", "--camera", "--calibration", "--policy"))):  # fmt: skip
        h = cli(cmd, "--help").stdout
        assert all(f in h for f in flags) and "lerobot" in h


# ---------------------------------------------------------------- bad input: one line, nothing left


def refused(fn, out: Path, *fragments) -> str:
    with pytest.raises(AnyviewError) as e:
        fn()
    msg = str(e.value)
    assert "\n" not in msg and all(f in msg for f in fragments), msg
    assert not out.exists() and not list(out.parent.glob(f".{out.name}.*"))
    return msg


def edited(exported: Path, dst: Path, drop: tuple[str, ...] = (), foreign: bool = True) -> Path:
    """A copy of the export without some features (info.json, the data and the episode columns);
    ``foreign``: without meta/anyview.json, as if LeRobot had recorded it elsewhere."""
    shutil.copytree(exported, dst)
    if foreign:
        (dst / "meta/anyview.json").unlink()
    info = json.loads((dst / "meta/info.json").read_text())
    for k in drop:
        info["features"].pop(k, None)
    (dst / "meta/info.json").write_text(json.dumps(info))
    for path in [*dst.glob("data/*/*.parquet"), *dst.glob("meta/episodes/*/*.parquet")]:
        t = pq.read_table(path)
        gone = [c for c in t.column_names if c in drop or any(c.startswith(f"{p}/") or c == p for p in drop)]
        pq.write_table(t.drop_columns(gone), path)
    return dst


def test_an_image_feature_imports_losslessly(exported, store, tmp_path):
    """Datasets recorded with use_videos=False keep PNG bytes in the parquet (struct<bytes, path>)."""
    import cv2

    src = edited(exported[0], tmp_path / "png")
    key = f"observation.images.{CAM}"
    info = json.loads((src / "meta/info.json").read_text())
    info["features"][key] = {k: v for k, v in info["features"][key].items() if k != "info"} | {"dtype": "image"}
    (src / "meta/info.json").write_text(json.dumps(info))
    shutil.rmtree(src / "videos")
    root = open_store(store)
    pngs = [{"bytes": cv2.imencode(".png", im[..., ::-1])[1].tobytes(), "path": None} for im in root["data/rgb"][:]]
    path = src / "data/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    pq.write_table(
        t.append_column(key, pa.array(pngs, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))), path
    )
    out = tmp_path / "s.zarr"
    import_lerobot(src, out, progress=False)
    np.testing.assert_array_equal(open_store(out)["data/rgb"][:], root["data/rgb"][:])


def test_store_without_rgb_is_refused(store, tmp_path):
    bad = tmp_path / "no_rgb.zarr"
    shutil.copytree(store, bad)
    shutil.rmtree(bad / "data/rgb")
    refused(lambda: export_lerobot(bad, tmp_path / "ds", progress=False), tmp_path / "ds", "data/rgb", "missing")


def test_existing_out_is_never_overwritten(exported, store, tmp_path):
    out, _ = exported
    before = (out / "meta/info.json").read_text()
    with pytest.raises(AnyviewError, match="already exists"):
        export_lerobot(store, out, progress=False)
    assert (out / "meta/info.json").read_text() == before
    r = cli("export", store, "--out", out)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "already exists" in r.stderr
    target = tmp_path / "b.zarr"
    import_lerobot(out, target, progress=False)
    with pytest.raises(AnyviewError, match="already exists"):
        import_lerobot(out, target, progress=False)


def test_a_v21_dataset_is_refused_with_lerobots_conversion(exported, tmp_path):
    old = edited(exported[0], tmp_path / "old_ds")
    info = json.loads((old / "meta/info.json").read_text())
    (old / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    out = tmp_path / "s.zarr"
    msg = refused(lambda: import_lerobot(old, out, progress=False), out, "v2.1", "convert_dataset_v21_to_v30",
                  "--repo-id=old_ds", f"--root={tmp_path}", "--push-to-hub=false")  # fmt: skip
    r = cli("import", "--format", "lerobot", old, "--out", out)
    assert r.returncode == 2 and r.stderr.strip() == f"anyview: error: {msg}"


def test_mismatched_episode_lengths_are_refused(exported, tmp_path):
    src = edited(exported[0], tmp_path / "short", foreign=False)
    path = src / "data/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    pq.write_table(t.filter(pc.not_equal(t.column("index"), 30)), path)  # a frame of episode 1 lost
    out = tmp_path / "s.zarr"
    refused(lambda: import_lerobot(src, out, progress=False), out, "file-000.parquet", "rows of episode 1", "length is")
    src = edited(exported[0], tmp_path / "long", foreign=False)
    path = src / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    lengths = t.column("length").to_numpy().copy()
    lengths[0] += 1
    pq.write_table(t.set_column(t.column_names.index("length"), "length", pa.array(lengths)), path)
    refused(lambda: import_lerobot(src, out, progress=False), out, "episode 0 has length", "meta/episodes")


def test_missing_video_file_is_refused(exported, tmp_path):
    src = edited(exported[0], tmp_path / "novideo", foreign=False)
    video = src / f"videos/observation.images.{CAM}/chunk-000/file-000.mp4"
    video.unlink()
    out = tmp_path / "s.zarr"
    refused(lambda: import_lerobot(src, out, progress=False), out, str(video), "missing")
    video.write_bytes(b"not a video")
    refused(lambda: import_lerobot(src, out, progress=False), out, str(video), "cannot be decoded")


def test_without_calibration_or_depth_only_the_policies_that_need_them_refuse(exported, store, tmp_path):
    cam_features = [lf.camera_key(CAM, w) for w in ("calib", "extrinsics", "intrinsics")]
    src = edited(exported[0], tmp_path / "nocal", drop=(*cam_features, f"camera/{CAM}"))
    out = tmp_path / "s.zarr"
    refused(lambda: import_lerobot(src, out, progress=False), out, "no calibration", "--calibration", "--policy")
    refused(lambda: import_lerobot(src, out, policy="cal_dp", progress=False), out, "no calibration", "cal_dp is told")
    r = import_lerobot(src, out, policy="dp", progress=False)
    s = open_store(out)
    assert r["calibration"] == "none" and s.attrs["calibration"] == "none" and s.attrs["task"] == "real"
    np.testing.assert_array_equal(s["meta/extrinsics"][0], np.eye(4))
    np.testing.assert_array_equal(s["data/depth"][:], open_store(store)["data/depth"][:])
    # A calibration file for every episode (here the store's first camera, as `anyview calibrate` writes it).
    root = open_store(store)
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"intrinsics": root["meta/intrinsics"][0].tolist(), "extrinsics": root["meta/extrinsics"][0].tolist(),
                               "width": 32, "height": 32}))  # fmt: skip
    out2 = tmp_path / "s2.zarr"
    assert import_lerobot(src, out2, calibration=cal, progress=False)["calibration"] == "file"
    np.testing.assert_allclose(open_store(out2)["meta/extrinsics"][2], root["meta/extrinsics"][0], atol=1e-7)

    src = edited(exported[0], tmp_path / "nodepth", drop=(lf.depth_key(CAM),))
    out3 = tmp_path / "s3.zarr"
    refused(lambda: import_lerobot(src, out3, progress=False), out3, "no depth", "--policy")
    refused(lambda: import_lerobot(src, out3, policy="dp3", progress=False), out3, "no depth", "dp3 lifts depth")
    refused(lambda: import_lerobot(src, out3, policy="stn_dp", progress=False), out3, "no canonical view")
    import_lerobot(src, out3, policy="cal_dp", progress=False)
    s = open_store(out3)
    assert s.attrs["depth"] == "none" and not s["data/depth"][:].any()
    np.testing.assert_array_equal(s["meta/calib"][:], root["meta/calib"][:])


def test_state_of_another_robot_and_unknown_policy_are_refused(exported, tmp_path):
    src = edited(exported[0], tmp_path / "joints")
    info = json.loads((src / "meta/info.json").read_text())
    info["features"]["observation.state"] = {"dtype": "float32", "shape": [6], "names": [f"joint{i}" for i in range(6)]}
    (src / "meta/info.json").write_text(json.dumps(info))
    out = tmp_path / "s.zarr"
    refused(
        lambda: import_lerobot(src, out, progress=False), out, "observation.state is float32 [6]", "joint0", "eef_x"
    )
    refused(lambda: import_lerobot(src, out, policy="nope", progress=False), out, "unknown policy 'nope'", "cal_dp")


def test_requirement_tables_name_real_policies():
    from anyview.policies import TRAINABLE

    assert set(NEEDS_DEPTH) | set(NEEDS_CALIBRATION) | set(NEEDS_CANONICAL) <= set(TRAINABLE)


# ---------------------------------------------------------------- LeRobot itself


def lerobot_python() -> Path | None:
    py = Path(os.environ.get("ANYVIEW_LEROBOT_PYTHON", REPO / ".venv-lerobot/bin/python"))
    return py if py.exists() else None


def run_client(*args) -> dict:
    py = lerobot_python()
    if py is None:
        pytest.skip("no LeRobot venv: `make lerobot-env` builds .venv-lerobot (or set ANYVIEW_LEROBOT_PYTHON)")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1",
           "HF_LEROBOT_HOME": str(Path(args[1]).parent / "hf_home")}  # fmt: skip
    r = subprocess.run([str(py), str(REPO / "tests/lerobot_client.py"), *map(str, args)], capture_output=True, text=True,
                       timeout=600, env=env, check=False)  # fmt: skip
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and lines, r.stderr[-3000:]
    return json.loads(lines[-1].removeprefix("RESULT "))


@pytest.mark.lerobot
@pytest.mark.parametrize("which", ["exported", "rolled"])
def test_lerobot_loads_the_export_offline(which, request, store, tmp_path):
    out, summary = request.getfixturevalue(which)
    root = open_store(store)
    ends = root["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    expect = {
        "camera": CAM, "fps": 10, "frames": int(ends[-1]), "episodes": len(ends), "task": task_description("pick_cube"),
        "per_episode": [{"from": int(a), "to": int(b), **{w: root[f"meta/{w}"][e].tolist() for w in ("calib", "extrinsics", "intrinsics")}}
                        for e, (a, b) in enumerate(zip(starts, ends))],
        "depth_sums": [int(d.sum()) for d in root["data/depth"][:].astype(np.int64)],
    }  # fmt: skip
    (tmp_path / "expect.json").write_text(json.dumps(expect))
    np.save(tmp_path / "rgb.npy", root["data/rgb"][:])
    r = run_client("check", out, "anyview/test", tmp_path / "expect.json", tmp_path / "rgb.npy")
    assert r["lerobot"] == "0.4.4" and r["problems"] == []
    for backend, got in r["backends"].items():
        assert (got["fps"], got["frames"], got["episodes"]) == (10, expect["frames"], 3), backend
        # LeRobot decodes the very frames anyview's own check decoded.
        assert got["psnr_db"] == pytest.approx(summary["psnr_db"][CAM], abs=0.05), backend
        assert got["delta"]["image"] == [2, 3, 32, 32] and got["delta"]["action"] == [8, 9]
        assert (
            got["delta"]["image_pad_first"] == [True, False] and got["delta"]["action_pad_last"] == [False] + [True] * 7
        )


@pytest.mark.lerobot
@pytest.mark.parametrize("kind", ["video", "image"])
def test_a_dataset_recorded_by_lerobot_imports(store, tmp_path, kind):
    root = open_store(store)
    arrays = {k: root[f"data/{k}"][:] for k in ("rgb", "depth", "state", "action")}
    arrays.update({k: root[f"meta/{k}"][:] for k in ("extrinsics", "intrinsics", "episode_ends")})
    np.savez(tmp_path / "eps.npz", **arrays)
    rec = tmp_path / "recorded"
    r = run_client("record", rec, "me/recorded", tmp_path / "eps.npz", kind)
    assert r["lerobot"] == "0.4.4" and r["codec"] == ("av1" if kind == "video" else None)
    out = tmp_path / "r.zarr"
    got = import_lerobot(rec, out, progress=False)
    assert (got["camera"], got["calibration"], got["depth"]) == ("front", "frames", True)
    s = open_store(out)
    for key in ("data/depth", "data/state", "data/action", "meta/episode_ends", "meta/extrinsics", "meta/intrinsics"):
        np.testing.assert_array_equal(s[key][:], root[key][:], err_msg=key)
    np.testing.assert_allclose(s["meta/calib"][:], root["meta/calib"][:], atol=1e-6)
    assert s.attrs["lerobot_tasks"] == ["pick up the cube"] and s.attrs["fps"] == 10
    if kind == "image":  # PNGs in the parquet: lossless
        np.testing.assert_array_equal(s["data/rgb"][:], root["data/rgb"][:])
    else:  # LeRobot's AV1 at crf 30, each episode encoded alone and the files concatenated
        assert psnr(s["data/rgb"][:], root["data/rgb"][:]) > 30
