"""`anyview import --format folder`: recorded episodes in the documented folder layout become a
store that the reader, `anyview info` and training accept; every malformed input is refused in
one line naming the file, and leaves nothing behind."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.data.importer import FolderImportError, Resize, export_folder, import_folder
from anyview.data.store import open_store

ANYVIEW = [sys.executable, "-m", "anyview"]
ARRAYS = ["data/rgb", "data/depth", "data/state", "data/action", "meta/episode_ends", "meta/calib",
          "meta/extrinsics", "meta/intrinsics", "meta/seed", "meta/success"]  # fmt: skip


@pytest.fixture(scope="module")
def sim_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "s.zarr"
    cached_generate("lift_cube", 2, path, image_size=32, workers=1, progress=False)
    return path


def cli(*args):
    return subprocess.run([*ANYVIEW, *map(str, args)], capture_output=True, text=True, timeout=120, check=False)


def poses(rng, t: int) -> np.ndarray:
    q = geo.quat_normalize(rng.normal(size=(t, 4)))
    return np.column_stack([rng.uniform(-0.5, 0.5, (t, 3)), q, rng.uniform(0, 0.04, (t, 2))]).astype(np.float32)


def camera_json(h: int, w: int, **extra) -> dict:
    ext = geo.pose_inv(geo.look_at([1.2, 0.4, 0.9], [0.5, 0.0, 0.1]))
    intr = [30.0, 30.0, (w - 1) / 2, (h - 1) / 2]
    return {"intrinsics": intr, "extrinsics": ext.tolist(), "calib": geo.pose_to_calib(ext).tolist(),
            "reprojection_error_px": 0.3, "images_used": ["a.png"], "images_rejected": [], **extra}  # fmt: skip


def make_folder(root, episodes: int = 2, frames: int = 3, h: int = 16, w: int = 16, seed: int = 0):
    """A small recordings folder in the documented layout: shared calibration, meta.json,
    states as .npy, actions as .csv with a header."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True)
    (root / "calibration.json").write_text(json.dumps(camera_json(h, w)))
    (root / "meta.json").write_text(json.dumps({"task": "pick_real", "fps": 15, "robot": "Franka"}))
    for e in range(episodes):
        ep = root / f"episode_{e:03d}"
        (ep / "rgb").mkdir(parents=True)
        (ep / "depth").mkdir()
        for t in range(frames):
            cv2.imwrite(str(ep / "rgb" / f"{t:06d}.png"), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
            cv2.imwrite(str(ep / "depth" / f"{t:06d}.png"), rng.integers(0, 3000, (h, w), dtype=np.uint16))
        np.save(ep / "states.npy", poses(rng, frames))
        np.savetxt(ep / "actions.csv", poses(rng, frames), fmt="%.9g", delimiter=",", header="x,y,z,qw,qx,qy,qz,gl,gr", comments="")
    return root


def assert_refused(src, out, *fragments, **kw):
    """The import fails with one line holding every fragment, and writes nothing at all."""
    with pytest.raises(FolderImportError) as e:
        import_folder(src, out, progress=False, **kw)
    msg = str(e.value)
    assert "\n" not in msg and all(f in msg for f in fragments), msg
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))
    return msg


def test_a_generated_store_survives_export_and_import(sim_store, tmp_path):
    folder = export_folder(sim_store, tmp_path / "rec", table_format="csv")
    # Every sim episode has its own camera: one calibration.json per episode, none shared.
    assert not (folder / "calibration.json").exists() and (folder / "episode_001/calibration.json").exists()
    assert cv2.imread(str(folder / "episode_000/depth/000000.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    out = tmp_path / "back.zarr"
    r = import_folder(folder, out, progress=False)
    a, b = open_store(sim_store), open_store(out)
    assert r["episodes"] == 2 and r["frames"] == a["data/state"].shape[0]
    for key in ARRAYS:  # depth is already whole millimetres, the tables are float32 written exactly
        np.testing.assert_array_equal(b[key][:], a[key][:], err_msg=key)
    for key in ("task", "fps", "view_space", "image_size"):
        assert b.attrs[key] == a.attrs[key]
    assert b.attrs["generator"].endswith("import folder")
    # The robot's joint positions (data/joints) travel as joints.csv and come back exactly.
    assert (folder / "episode_000/joints.csv").exists()
    np.testing.assert_array_equal(b["data/joints"][:], a["data/joints"][:])


def test_joint_positions_are_optional_per_recording(tmp_path):
    src = make_folder(tmp_path / "rec")
    out = tmp_path / "nojoints.zarr"
    import_folder(src, out, progress=False)
    assert "data/joints" not in open_store(out)  # the store opens and trains without them
    rng = np.random.default_rng(1)
    for e in (0, 1):
        np.save(src / f"episode_{e:03d}/joints.npy", rng.uniform(-1, 1, (3, 9)).astype(np.float32))
    out = tmp_path / "joints.zarr"
    import_folder(src, out, progress=False)
    j = open_store(out)["data/joints"][:]
    assert j.shape == (6, 9) and j.dtype == np.float32
    np.testing.assert_array_equal(j[3:], np.load(src / "episode_001/joints.npy"))


def test_crop_and_resize_keep_the_camera_consistent(sim_store, tmp_path):
    """A sim episode blown up 2x and padded 16 px left and right (64x96, principal point moved
    with it): centre-crop and resize to 32 px must give back its pixels and its intrinsics."""
    root = open_store(sim_store)
    n = int(root["meta/episode_ends"][0])
    rng = np.random.default_rng(1)
    src = tmp_path / "wide"
    ep = src / "episode_000"
    (ep / "rgb").mkdir(parents=True)
    (ep / "depth").mkdir()
    up = np.ones((2, 2), np.uint8)
    for t in range(n):
        big_rgb = np.stack([np.kron(root["data/rgb"][t][..., c], up) for c in range(3)], axis=-1)
        big_depth = np.kron(root["data/depth"][t], up.astype(np.uint16))
        rgb = np.concatenate([rng.integers(0, 256, (64, 16, 3)), big_rgb, rng.integers(0, 256, (64, 16, 3))], axis=1)
        depth = np.concatenate([rng.integers(1, 9000, (64, 16)), big_depth, rng.integers(1, 9000, (64, 16))], axis=1)
        cv2.imwrite(str(ep / "rgb" / f"{t:06d}.png"), rgb.astype(np.uint8)[..., ::-1])
        cv2.imwrite(str(ep / "depth" / f"{t:06d}.png"), depth.astype(np.uint16))
    np.save(ep / "states.npy", root["data/state"][:n])
    np.save(ep / "actions.npy", root["data/action"][:n])
    fx, fy, cx, cy = root["meta/intrinsics"][0].astype(np.float64)
    intr = [2 * fx, 2 * fy, 2 * cx + 0.5 + 16, 2 * cy + 0.5]  # the same camera at 64x96 px
    cam = {"intrinsics": intr, "extrinsics": root["meta/extrinsics"][0].astype(np.float64).tolist(), "width": 96, "height": 64}
    (src / "calibration.json").write_text(json.dumps(cam))

    assert_refused(src, tmp_path / "square.zarr", "episode_000/rgb/000000.png", "96x64", "not square", "--image-size")
    out = tmp_path / "crop.zarr"
    r = import_folder(src, out, image_size=32, progress=False)
    b = open_store(out)
    assert r["source_image_sizes"] == [(64, 96)] and b.attrs["image_size"] == [32, 32]
    np.testing.assert_array_equal(b["data/rgb"][:], root["data/rgb"][:n])  # padding cropped, 2x2 blocks averaged
    np.testing.assert_array_equal(b["data/depth"][:], root["data/depth"][:n])  # nearest: no depth invented
    np.testing.assert_allclose(b["meta/intrinsics"][0], root["meta/intrinsics"][0], atol=1e-5)
    np.testing.assert_allclose(b["meta/calib"][0], root["meta/calib"][0], atol=1e-6)
    assert b["meta/seed"][0] == 0 and bool(b["meta/success"][0])  # no episode.json: the folder's index, success


def test_depth_is_sampled_at_the_pixel_the_new_intrinsics_point_at():
    # 60x48 -> crop x 6..54 -> 16 px: output pixel u' sees recorded u = 3u' + 1 + 6 (its centre).
    v, u = np.mgrid[0:48, 0:60]
    resize = Resize(48, 60, 16)
    out = resize.depth((1000 * v + u).astype(np.uint16))
    vv, uu = np.mgrid[0:16, 0:16]
    np.testing.assert_array_equal(out, 1000 * (3 * vv + 1) + 3 * uu + 1 + 6)
    # The same pixel through the cameras: a point seen at recorded (u, v) is seen at (u', v').
    k = np.array([40.0, 40.0, 29.5, 23.5])
    p = geo.backproject([3 * 5 + 1 + 6, 3 * 9 + 1], 2.0, k)
    np.testing.assert_allclose(geo.project(p, resize.intrinsics(k))[0], [5, 9], atol=1e-9)


def test_real_folder_imports_opens_in_info_and_trains(tmp_path):
    from anyview.train import TrainConfig, train

    src = make_folder(tmp_path / "rec", episodes=3, frames=6, h=24, w=32)
    own = camera_json(24, 32)
    own["intrinsics"] = {"fx": 25.0, "fy": 26.0, "cx": 15.0, "cy": 12.0}  # the dict form is read too
    (src / "episode_002/calibration.json").write_text(json.dumps(own))
    (src / "episode_001/episode.json").write_text(json.dumps({"seed": 41, "success": False}))
    out = tmp_path / "real.zarr"
    r = cli("import", src, "--out", out, "--image-size", 16)
    assert r.returncode == 0, r.stderr
    assert "3 episodes, 18 frames, 16x16 px (recorded 32x24)" in r.stdout
    b = open_store(out)
    assert b.attrs["task"] == "pick_real" and b.attrs["fps"] == 15 and b.attrs["view_space"] == "real"
    assert b["meta/seed"][:].tolist() == [0, 41, 2] and b["meta/success"][:].tolist() == [True, False, True]
    # Shared camera for episodes 0-1, the override for 2; 32x24 cropped by 4 px left and right to
    # 24x24, then scaled by 16/24 about the image's edge (pixel centres at integers).
    k = 16 / 24
    np.testing.assert_allclose(b["meta/intrinsics"][0], [30 * k, 30 * k, (15.5 - 4 + 0.5) * k - 0.5, (11.5 + 0.5) * k - 0.5], rtol=1e-6)
    np.testing.assert_allclose(b["meta/intrinsics"][2], [25 * k, 26 * k, (15.0 - 4 + 0.5) * k - 0.5, (12 + 0.5) * k - 0.5], rtol=1e-6)
    np.testing.assert_allclose(b["meta/calib"][2], geo.pose_to_calib(np.asarray(own["extrinsics"])), atol=1e-6)
    np.testing.assert_allclose(b["data/action"][6:12], np.loadtxt(src / "episode_001/actions.csv", delimiter=",", skiprows=1))

    info = cli("info", out)
    assert info.returncode == 0, info.stderr
    assert "task pick_real, 3 episodes, 18 frames" in info.stdout and "view space real" in info.stdout

    cfg = TrainConfig.from_dict({
        "batch_size": 4, "epochs": 1, "stage2_epochs": 1, "max_steps": 2, "val_fraction": 0.0, "threads": 1,
        "policy": {"image_size": 16, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2},
    })  # fmt: skip
    result = train("cal_dp", out, tmp_path / "run", cfg, progress=False)
    assert result["steps"] == 2 and (tmp_path / "run" / "stage1").is_dir() and Path(result["checkpoint"]).exists()


def _write(path, text):
    path.write_text(text)


def _calib(src, **changes):
    """Rewrite the shared calibration with some entries changed (None: removed)."""
    d = {k: v for k, v in {**camera_json(16, 16), **changes}.items() if v is not None}
    (src / "calibration.json").write_text(json.dumps(d))


def _rgb_resized(path, h, w):
    cv2.imwrite(str(path), np.zeros((h, w, 3), np.uint8))


# (what is broken, how, fragments the one-line error must hold)
BROKEN = {
    "missing calibration": (lambda s: (s / "calibration.json").unlink(), ["rec/calibration.json", "missing", "episode_000"]),
    "calibration not JSON": (lambda s: _write(s / "calibration.json", "{intrinsics: "), ["rec/calibration.json", "not valid JSON"]),
    "calibration lacks intrinsics": (lambda s: _calib(s, intrinsics=None), ["rec/calibration.json", "'intrinsics'"]),
    "calib and extrinsics disagree": (lambda s: _calib(s, calib=[0, 0, 1, 1, 0, 0, 0]), ["rec/calibration.json", "different poses"]),
    "extrinsics not rigid": (lambda s: _calib(s, calib=None, extrinsics=(2 * np.eye(4)).tolist()), ["rec/calibration.json", "not a rigid"]),
    "intrinsics of another resolution": (lambda s: _write(s / "calibration.json", json.dumps(camera_json(480, 640))),
                                         ["rec/calibration.json", "principal point", "episode_000/rgb/000000.png"]),
    "calibration size differs": (lambda s: _calib(s, width=640, height=480), ["rec/calibration.json", "640x480", "16x16"]),
    "depth frame missing": (lambda s: (s / "episode_001/depth/000002.png").unlink(), ["episode_001/depth", "2 frames", "rgb/ has 3"]),
    "frame numbering gap": (lambda s: (s / "episode_000/rgb/000001.png").rename(s / "episode_000/rgb/000007.png"),
                            ["episode_000/rgb", "no frame 1"]),
    "frame not numbered": (lambda s: _rgb_resized(s / "episode_000/rgb/first.png", 16, 16), ["episode_000/rgb/first.png", "index"]),
    "states too short": (lambda s: np.save(s / "episode_001/states.npy", poses(np.random.default_rng(0), 2)),
                         ["episode_001/states.npy", "2 rows", "3 frames"]),
    "actions too long": (lambda s: np.savetxt(s / "episode_000/actions.csv", poses(np.random.default_rng(0), 4), delimiter=","),
                         ["episode_000/actions.csv", "4 rows", "3 frames"]),
    "states and actions missing": (lambda s: (s / "episode_000/actions.csv").unlink(), ["episode_000/actions.npy", "missing"]),
    "state width 8": (lambda s: np.save(s / "episode_000/states.npy", poses(np.random.default_rng(0), 3)[:, :8]),
                      ["episode_000/states.npy", "(3, 8)", "[T, 9]"]),
    "csv row width": (lambda s: _write(s / "episode_001/actions.csv", "1,0,0,1,0,0,0,0,0\n1,0,0,1,0,0,0,0\n1,0,0,1,0,0,0,0,0\n"),
                      ["episode_001/actions.csv:2", "8 values"]),
    "NaN in states": (lambda s: np.save(s / "episode_001/states.npy", np.where(np.arange(9) == 0, np.nan, poses(np.random.default_rng(0), 3))),
                      ["episode_001/states.npy", "frame 0", "NaN"]),
    "nan in an actions csv": (lambda s: _write(s / "episode_000/actions.csv", "0,0,0,1,0,0,0,0,0\n0,0,0,1,0,0,0,nan,0\n0,0,0,1,0,0,0,0,0\n"),
                              ["episode_000/actions.csv", "frame 1", "NaN"]),
    "not a quaternion": (lambda s: np.save(s / "episode_000/states.npy", np.zeros((3, 9), np.float32)),
                         ["episode_000/states.npy", "norm 0", "qw qx qy qz"]),
    "8-bit depth": (lambda s: cv2.imwrite(str(s / "episode_001/depth/000001.png"), np.zeros((16, 16), np.uint8)),
                    ["episode_001/depth/000001.png", "uint8", "16-bit"]),
    "unreadable image": (lambda s: _write(s / "episode_001/rgb/000002.png", "not a png"), ["episode_001/rgb/000002.png", "cannot be read"]),
    "grey rgb": (lambda s: cv2.imwrite(str(s / "episode_000/rgb/000000.png"), np.zeros((16, 16), np.uint8)),
                 ["episode_000/rgb/000000.png", "8-bit colour"]),
    "frame of another size": (lambda s: _rgb_resized(s / "episode_001/rgb/000001.png", 16, 20),
                              ["episode_001/rgb/000001.png", "20x16", "16x16"]),
    "depth of another size": (lambda s: cv2.imwrite(str(s / "episode_000/depth/000002.png"), np.zeros((8, 8), np.uint16)),
                              ["episode_000/depth/000002.png", "8x8", "aligned"]),
    "unknown meta key": (lambda s: _write(s / "meta.json", json.dumps({"task": "x", "fsp": 10})), ["rec/meta.json", "'fsp'"]),
    "episode.json seed type": (lambda s: _write(s / "episode_000/episode.json", json.dumps({"seed": "3"})),
                               ["episode_000/episode.json", "'seed'"]),
    "no episodes": (lambda s: [p.rename(s / f"take_{p.name}") for p in sorted(s.glob("episode_*"))], ["rec", "no episode_<N> folders"]),
    "joints in one episode only": (lambda s: np.save(s / "episode_001/joints.npy", np.zeros((3, 9), np.float32)),
                                   ["episode_000/joints.npy", "missing", "every episode or none"]),
    "joints too short": (lambda s: [np.save(s / f"episode_{e:03d}/joints.npy", np.zeros((3 - e, 9), np.float32)) for e in (0, 1)],
                         ["episode_001/joints.npy", "2 rows", "3 frames"]),
    "NaN in joints": (lambda s: [np.save(s / f"episode_{e:03d}/joints.npy", np.full((3, 9), np.nan if e else 0.0, np.float32)) for e in (0, 1)],
                      ["episode_001/joints.npy", "frame 0", "NaN"]),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BROKEN))
def test_each_malformed_input_is_one_line_naming_the_file(tmp_path, case):
    src = make_folder(tmp_path / "rec")
    breaks, fragments = BROKEN[case]
    breaks(src)
    assert_refused(src, tmp_path / "out" / "d.zarr", *fragments)


def test_episodes_of_different_sizes_need_image_size(tmp_path):
    src = make_folder(tmp_path / "rec", episodes=1, h=16, w=16)
    make_folder(tmp_path / "other", episodes=1, h=24, w=24, seed=1)
    (tmp_path / "other/episode_000").rename(src / "episode_001")
    (src / "episode_001/calibration.json").write_text(json.dumps(camera_json(24, 24)))
    # The second episode fails after the first was written: still nothing is left behind.
    assert_refused(src, tmp_path / "d.zarr", "episode_001/rgb/000000.png", "24x24", "16x16", "--image-size")
    assert import_folder(src, tmp_path / "d.zarr", image_size=16, progress=False)["source_image_sizes"] == [(16, 16), (24, 24)]


def test_cli_refusals_are_one_line_and_never_overwrite(tmp_path):
    src = make_folder(tmp_path / "rec", episodes=1)
    out = tmp_path / "d.zarr"
    cv2.imwrite(str(src / "episode_000/depth/000001.png"), np.zeros((16, 16, 3), np.uint8))
    r = cli("import", src, "--out", out)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("anyview: error: ") and "episode_000/depth/000001.png" in lines[0] and "16-bit" in lines[0]
    assert not out.exists() and not list(tmp_path.glob(".d.zarr*"))

    cv2.imwrite(str(src / "episode_000/depth/000001.png"), np.ones((16, 16), np.uint16))
    assert cli("import", src, "--out", out).returncode == 0
    before = open_store(out)["data/depth"][:]
    r = cli("import", src, "--out", out)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "already exists" in r.stderr
    np.testing.assert_array_equal(open_store(out)["data/depth"][:], before)


def test_pm_dp_trains_on_a_real_recording_given_its_workspace_box(tmp_path):
    # A real store's task has no registered workspace: pm_dp must be told the box that scales its
    # point maps, and says so in one line when it is not.
    from anyview.errors import BadConfigError
    from anyview.train import TrainConfig, train

    src = make_folder(tmp_path / "rec", episodes=2, frames=5, h=16, w=16)
    out = tmp_path / "real.zarr"
    assert cli("import", src, "--out", out).returncode == 0
    policy = {"image_size": 16, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32],
              "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2}  # fmt: skip
    base = {"batch_size": 4, "epochs": 1, "max_steps": 2, "val_fraction": 0.0, "threads": 1}
    with pytest.raises(BadConfigError, match=r"no registered workspace; set policy\.extra\.pm_box_lo"):
        train("pm_dp", out, tmp_path / "nobox", TrainConfig.from_dict({**base, "policy": policy}), progress=False)
    assert not (tmp_path / "nobox" / "checkpoints").exists()
    box = {"pm_box_lo": [0.2, -0.4, -0.2], "pm_box_hi": [0.9, 0.4, 0.4]}
    cfg = TrainConfig.from_dict({**base, "policy": {**policy, "extra": box}})
    result = train("pm_dp", out, tmp_path / "run", cfg, progress=False)
    assert result["steps"] == 2 and Path(result["checkpoint"]).exists()
