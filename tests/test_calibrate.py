"""anyview calibrate: checkerboards rendered in MuJoCo at known poses come back within 5 mm and 0.5°."""

import json
import subprocess
import sys

import cv2
import mujoco
import numpy as np
import pytest

from anyview import geometry as geo
from anyview.calibrate import Board, CalibrationError, calibrate, order_corners
from anyview.errors import AnyviewError, BadConfigError
from anyview.sim.render import RenderSettings, RgbdRenderer

COLS, ROWS, SQUARE = 9, 6, 0.03
W, H, FOVY = 640, 480, 45.0
INTR = geo.intrinsics_from_fovy(FOVY, W, H)  # the convention of anyview's own cameras
MM, DEG = 5.0, 0.5  # the tolerances
CENTRE = np.array([(COLS - 1) * SQUARE / 2, (ROWS - 1) * SQUARE / 2, 0.0])  # board frame
# The board lying face up on the table, turned 20° about the vertical; board z points down.
BOARD_ON_TABLE = geo.make_pose(
    geo.quat_to_mat(geo.quat_from_rotvec([0, 0, np.deg2rad(20)])) @ np.diag([1.0, -1.0, -1.0]), [0.45, 0.05, 0.82]
)
# The fixed camera of the board-pose tests, OpenCV convention, looking at the board's centre.
BASE_FROM_CAM = geo.look_at([1.05, 0.35, 1.3], geo.transform_points(BOARD_ON_TABLE, CENTRE))


def board_xml() -> str:
    """The board in its own frame: coplanar squares (no side walls that would shift the
    corners in oblique views) whose faces lie in z = 0, on a white margin plate behind them."""
    h = 0.0005
    mat = 'material="matte" group="1"'
    plate = (
        f'<geom type="box" size="{(COLS + 3) * SQUARE / 2} {(ROWS + 3) * SQUARE / 2} {h}" '
        f'pos="{CENTRE[0]} {CENTRE[1]} {3 * h}" rgba="0.95 0.95 0.95 1" {mat}/>'
    )
    geoms = [plate]
    for a in range(-1, COLS):
        for b in range(-1, ROWS):
            grey = 0.05 if (a + b) % 2 == 0 else 0.95  # the square outside the origin is black
            geoms.append(
                f'<geom type="box" size="{SQUARE / 2} {SQUARE / 2} {h}" pos="{(a + 0.5) * SQUARE} '
                f'{(b + 0.5) * SQUARE} {h}" rgba="{grey} {grey} {grey} 1" {mat}/>'
            )
    return f"""
<mujoco>
  <visual><headlight ambient="0.7 0.7 0.7" diffuse="0.3 0.3 0.3" specular="0 0 0"/><map znear="0.01"/></visual>
  <asset><material name="matte" specular="0" shininess="0" reflectance="0"/></asset>
  <statistic extent="2" center="0 0 1"/>
  <worldbody>
    <geom type="plane" group="1" size="3 3 0.1" rgba="0.4 0.45 0.5 1"/>
    <body name="board" mocap="true">{"".join(geoms)}</body>
    <camera name="cam" pos="0 0 2"/>
  </worldbody>
</mujoco>"""


class BoardScene:
    """A checkerboard and a camera in a bare MuJoCo world (world frame = robot base frame)."""

    def __init__(self):
        self.model = mujoco.MjModel.from_xml_string(board_xml())
        self.data = mujoco.MjData(self.model)
        self.cam = self.model.camera("cam").id
        self.renderer = RgbdRenderer(self.model, W, H, RenderSettings(msaa_samples=4))

    def render(self, base_from_board: np.ndarray | None, base_from_cam: np.ndarray) -> np.ndarray:
        """BGR image; ``base_from_board`` None hides the board under the floor."""
        pose = base_from_board if base_from_board is not None else geo.make_pose(np.eye(3), [0, 0, -1])
        self.data.mocap_pos[0] = pose[:3, 3]
        self.data.mocap_quat[0] = geo.mat_to_quat(pose[:3, :3])
        # A MuJoCo camera looks along its -z with y up; OpenCV's along +z with y down.
        self.model.cam_pos[self.cam] = base_from_cam[:3, 3]
        self.model.cam_quat[self.cam] = geo.mat_to_quat(base_from_cam[:3, :3] @ np.diag([1.0, -1.0, -1.0]))
        self.model.cam_fovy[self.cam] = FOVY
        mujoco.mj_forward(self.model, self.data)
        rgb, _ = self.renderer.render(self.data, self.cam)
        return np.ascontiguousarray(rgb[..., ::-1])


@pytest.fixture(scope="module")
def scene():
    s = BoardScene()
    yield s
    s.renderer.close()


def rot(rotvec_deg) -> np.ndarray:
    return geo.quat_to_mat(geo.quat_from_rotvec(np.deg2rad(rotvec_deg)))


def facing_camera(base_from_cam, centre_cam, tilt_deg, spin_deg=0.0) -> np.ndarray:
    """``T_base_from_board`` of a board whose centre is at ``centre_cam`` (camera frame),
    its face towards the camera, tilted by ``tilt_deg`` (rotation vector) and spun in its plane."""
    r = rot(tilt_deg) @ rot([0, 0, spin_deg])
    cam_from_board = geo.make_pose(r, np.asarray(centre_cam) - r @ CENTRE)
    return base_from_cam @ cam_from_board


# Board poses in front of a camera, different enough to pin down its intrinsics.
VARIED = [
    ([0.00, 0.00, 0.55], [30, 0, 0], 0),
    ([0.08, 0.05, 0.60], [0, 35, 0], 10),
    ([-0.08, -0.05, 0.65], [-30, 20, 0], -15),
    ([0.06, -0.06, 0.50], [20, -30, 0], 25),
    ([-0.05, 0.06, 0.70], [-20, -25, 0], -30),
    ([0.00, 0.04, 0.60], [40, 10, 0], 90),
    ([0.03, -0.03, 0.75], [-10, 40, 0], 5),
    ([-0.04, 0.00, 0.55], [15, 15, 0], 180),
]


def pose_error(est, truth) -> tuple[float, float]:
    """Position error of the camera (mm) and rotation error (degrees) of two T_cam_from_base."""
    est, truth = np.asarray(est), np.asarray(truth)
    dt = np.linalg.norm(geo.pose_inv(est)[:3, 3] - geo.pose_inv(truth)[:3, 3]) * 1000
    dq = geo.mat_to_quat(est[:3, :3] @ truth[:3, :3].T)
    return dt, float(np.degrees(np.linalg.norm(geo.quat_to_rotvec(dq))))


def write_json(path, obj):
    path.write_text(json.dumps(obj, default=lambda a: np.asarray(a).tolist()))
    return path


def intrinsics_json(tmp_path):
    fx, fy, cx, cy = INTR
    return write_json(
        tmp_path / "intr.json", {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": W, "height": H, "dist": [0] * 5}
    )


# ---------------------------------------------------------------- the board frame


def test_board_object_points_and_parsing():
    b = Board.parse("9x6", 0.03)
    p = b.object_points()
    assert p.shape == (54, 3)
    np.testing.assert_allclose(p[1], [0.03, 0, 0])  # i runs fastest, along the COLS corners
    np.testing.assert_allclose(p[9], [0, 0.03, 0])
    np.testing.assert_allclose(p[-1], [8 * 0.03, 5 * 0.03, 0])
    assert Board.parse(" 7 X 4 ", 0.025) == Board(7, 4, 0.025)


@pytest.mark.parametrize("spin", [0, 90, 180, 270])
def test_corner_order_does_not_depend_on_the_detector(scene, spin):
    """Any of the four orders the detector may return maps to the board's own order, which
    projects from the true pose; spun boards make the detector start at different corners."""
    base_from_board = facing_camera(BASE_FROM_CAM, [0, 0, 0.6], [25, -15, 0], spin)
    gray = cv2.cvtColor(scene.render(base_from_board, BASE_FROM_CAM), cv2.COLOR_BGR2GRAY)
    ok, c = cv2.findChessboardCorners(gray, (COLS, ROWS))
    assert ok
    board = Board(COLS, ROWS, SQUARE)
    truth, _ = geo.project_base_points(
        geo.transform_points(base_from_board, board.object_points()), geo.pose_inv(BASE_FROM_CAM), INTR
    )
    g = c.reshape(ROWS, COLS, 2)
    for order in (g, g[:, ::-1], g[::-1], g[::-1, ::-1]):
        got = order_corners(order.reshape(-1, 2), gray, board)
        assert np.abs(got - truth).max() < 1.0


# ---------------------------------------------------------------- --board-pose


def test_cli_known_board_pose_given_intrinsics(scene, tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    board_img = scene.render(BOARD_ON_TABLE, BASE_FROM_CAM)
    cv2.imwrite(str(imgs / "a.png"), board_img)
    noisy = np.clip(board_img + np.random.default_rng(0).normal(0, 3, board_img.shape), 0, 255).astype(np.uint8)
    cv2.imwrite(str(imgs / "b.png"), noisy)
    cv2.imwrite(str(imgs / "empty.png"), scene.render(None, BASE_FROM_CAM))  # no board: rejected
    cv2.imwrite(str(imgs / "small.png"), board_img[:240, :320])  # another camera's size: rejected
    (imgs / "notes.txt").write_text("not an image")  # ignored
    bp = write_json(tmp_path / "board.json", {"T_base_from_board": BOARD_ON_TABLE})
    out = tmp_path / "calib" / "out.json"
    r = subprocess.run(
        [sys.executable, "-m", "anyview", "calibrate", "--images", str(imgs), "--board", "9x6", "--square",
         str(SQUARE), "--board-pose", str(bp), "--intrinsics", str(intrinsics_json(tmp_path)), "--out", str(out)],
        check=False, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    truth = geo.pose_inv(BASE_FROM_CAM)
    dt, dr = pose_error(res["extrinsics"], truth)
    assert dt < MM and dr < DEG, (dt, dr)
    np.testing.assert_allclose(geo.calib_to_pose(res["calib"]), res["extrinsics"], atol=1e-9)
    assert len(res["calib"]) == 7 and res["calib"][3] >= 0
    np.testing.assert_allclose(res["intrinsics"], INTR)
    assert res["images_used"] == ["a.png", "b.png"]
    assert res["images_rejected"] == ["empty.png", "small.png"]
    assert "board found" in res["rejected_reasons"]["empty.png"]
    assert "320x240" in res["rejected_reasons"]["small.png"]
    assert 0 < res["reprojection_error_px"] < 0.5
    assert list(res["per_image_error_px"]) == ["a.png", "b.png"]
    assert all(0 < e < 0.5 for e in res["per_image_error_px"].values())
    assert "empty.png" in r.stdout and str(out) in r.stdout
    # an earlier calibration's output serves as --intrinsics
    again = calibrate(imgs, "9x6", SQUARE, board_pose=bp, intrinsics=out)
    np.testing.assert_allclose(again["extrinsics"], res["extrinsics"], atol=1e-9)


@pytest.mark.parametrize("spin", [0, 90, 180, 270])
def test_turned_board_still_gives_its_true_pose(scene, tmp_path, spin):
    """A board turned in its plane about its centre (by 180°: the same corners, other squares
    where the old ones were) is given, and must come back with, its turned pose."""
    base_from_board = BOARD_ON_TABLE @ geo.make_pose(rot([0, 0, spin]), CENTRE - rot([0, 0, spin]) @ CENTRE)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    cv2.imwrite(str(imgs / "a.png"), scene.render(base_from_board, BASE_FROM_CAM))
    res = calibrate(imgs, "9x6", SQUARE, board_pose={"T_base_from_board": base_from_board.tolist()},
                    intrinsics=intrinsics_json(tmp_path))  # fmt: skip
    dt, dr = pose_error(res["extrinsics"], geo.pose_inv(BASE_FROM_CAM))
    assert dt < MM and dr < DEG, (dt, dr)


def test_estimated_intrinsics(scene, tmp_path):
    """No --intrinsics: the board at the known pose plus the board held at other tilts."""
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    cv2.imwrite(str(imgs / "on_table.png"), scene.render(BOARD_ON_TABLE, BASE_FROM_CAM))
    for k, (c, tilt, spin) in enumerate(VARIED):
        cv2.imwrite(
            str(imgs / f"held_{k}.png"), scene.render(facing_camera(BASE_FROM_CAM, c, tilt, spin), BASE_FROM_CAM)
        )
    bp = write_json(tmp_path / "board.json", {"T_base_from_board": BOARD_ON_TABLE, "images": ["on_table.png"]})
    res = calibrate(imgs, "9x6", SQUARE, board_pose=bp)
    assert res["intrinsics_source"] == "estimated"
    np.testing.assert_allclose(res["intrinsics"][:2], INTR[:2], rtol=0.01)
    np.testing.assert_allclose(res["intrinsics"][2:], INTR[2:], atol=4.0)
    dt, dr = pose_error(res["extrinsics"], geo.pose_inv(BASE_FROM_CAM))
    assert dt < MM and dr < DEG, (dt, dr)
    assert len(res["images_used"]) == 1 + len(VARIED) and res["images_rejected"] == []
    assert list(res["per_image_error_px"]) == ["on_table.png"]


# ---------------------------------------------------------------- --hand-eye


GRIPPER_FROM_BOARD = geo.make_pose(rot([180, 0, 30]), [0.02, -0.05, 0.08])  # the board's mount on the gripper
CAM_FROM_GRIPPER = geo.make_pose(rot([5, -10, 90]), [0.03, 0.06, -0.05])  # a wrist camera's mount


def test_hand_eye_board_on_the_gripper(scene, tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    poses = {}
    for k, (c, tilt, spin) in enumerate(VARIED[:6]):
        base_from_board = facing_camera(BASE_FROM_CAM, c, tilt, spin)
        cv2.imwrite(str(imgs / f"{k}.png"), scene.render(base_from_board, BASE_FROM_CAM))
        poses[f"{k}.png"] = base_from_board @ geo.pose_inv(GRIPPER_FROM_BOARD)  # T_base_from_gripper
    he = write_json(tmp_path / "poses.json", {"mount": "gripper", "poses": poses})
    given = calibrate(imgs, "9x6", SQUARE, hand_eye=he, intrinsics=intrinsics_json(tmp_path))
    estimated = calibrate(imgs, "9x6", SQUARE, hand_eye=he)  # six tilted boards pin down the intrinsics too
    for res in (given, estimated):
        dt, dr = pose_error(res["extrinsics"], geo.pose_inv(BASE_FROM_CAM))
        assert dt < MM and dr < DEG, (res["intrinsics_source"], dt, dr)
        dt, dr = pose_error(res["T_gripper_from_board"], GRIPPER_FROM_BOARD)
        assert dt < MM and dr < DEG, (res["intrinsics_source"], dt, dr)
        assert res["mode"] == "hand-eye" and len(res["images_used"]) == 6 and res["reprojection_error_px"] < 0.5
    assert estimated["intrinsics_source"] == "estimated"
    np.testing.assert_allclose(estimated["intrinsics"][:2], INTR[:2], rtol=0.01)


def test_hand_eye_camera_on_the_gripper(scene, tmp_path):
    """mount "world": the board stays on the table, the camera rides on the wrist."""
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    target = geo.transform_points(BOARD_ON_TABLE, CENTRE)
    poses = {}
    for k, eye in enumerate([[1.0, 0.3, 1.3], [0.8, -0.3, 1.4], [0.6, 0.5, 1.25], [1.1, -0.1, 1.1], [0.5, 0.0, 1.5]]):
        base_from_cam = geo.look_at(eye, target + 0.02 * np.sin([k, 2 * k, 3 * k]))
        cv2.imwrite(str(imgs / f"{k}.png"), scene.render(BOARD_ON_TABLE, base_from_cam))
        poses[f"{k}.png"] = base_from_cam @ CAM_FROM_GRIPPER  # T_base_from_gripper
    reference = poses["2.png"]
    he = {"mount": "world", "poses": {k: v.tolist() for k, v in poses.items()}, "reference_pose": reference.tolist()}
    res = calibrate(imgs, "9x6", SQUARE, hand_eye=he, intrinsics=intrinsics_json(tmp_path))
    dt, dr = pose_error(res["extrinsics"], CAM_FROM_GRIPPER @ geo.pose_inv(reference))
    assert dt < MM and dr < DEG, (dt, dr)
    dt, dr = pose_error(res["T_cam_from_gripper"], CAM_FROM_GRIPPER)
    assert dt < MM and dr < DEG, (dt, dr)
    dt, dr = pose_error(geo.pose_inv(res["T_base_from_board"]), geo.pose_inv(BOARD_ON_TABLE))
    assert dt < MM and dr < DEG, (dt, dr)


def test_hand_eye_without_rotation_is_refused(scene, tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    poses = {}
    for k, c in enumerate([[0, 0, 0.6], [0.05, 0, 0.6], [0, 0.05, 0.65]]):
        base_from_board = facing_camera(BASE_FROM_CAM, c, [20, 10, 0])  # the gripper only translates
        cv2.imwrite(str(imgs / f"{k}.png"), scene.render(base_from_board, BASE_FROM_CAM))
        poses[f"{k}.png"] = (base_from_board @ geo.pose_inv(GRIPPER_FROM_BOARD)).tolist()
    with pytest.raises(CalibrationError, match="two different axes"):
        calibrate(imgs, "9x6", SQUARE, hand_eye={"poses": poses}, intrinsics=intrinsics_json(tmp_path))


# ---------------------------------------------------------------- errors a user can make


def one_line_error(exc_type, match, **kwargs):
    with pytest.raises(exc_type, match=match) as e:
        calibrate(**kwargs)
    assert isinstance(e.value, AnyviewError) and "\n" not in str(e.value)


def test_user_errors_are_one_line(scene, tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    blank = scene.render(None, BASE_FROM_CAM)
    for k in range(2):
        cv2.imwrite(str(imgs / f"blank{k}.png"), blank)
    bp = {"T_base_from_board": BOARD_ON_TABLE.tolist()}
    ok = {"images": imgs, "board": "9x6", "square": SQUARE, "board_pose": bp}
    one_line_error(BadConfigError, "does not exist", **{**ok, "images": tmp_path / "nope"})
    (tmp_path / "txt").mkdir()
    (tmp_path / "txt" / "a.txt").write_text("x")
    one_line_error(BadConfigError, "holds no images", **{**ok, "images": tmp_path / "txt"})
    for spec, msg in [("9by6", "COLSxROWS"), ("9x", "COLSxROWS"), ("2x5", "at least 3"), ("8x6", "180 degrees"),
                      ("9x7", "180 degrees")]:  # fmt: skip
        one_line_error(BadConfigError, msg, **{**ok, "board": spec})
    one_line_error(BadConfigError, "positive", **{**ok, "square": -0.03})
    one_line_error(BadConfigError, "millimetres", **{**ok, "square": 30.0})
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    one_line_error(BadConfigError, "not valid JSON", **{**ok, "board_pose": bad})
    one_line_error(BadConfigError, "does not exist", **{**ok, "board_pose": tmp_path / "missing.json"})
    one_line_error(
        BadConfigError,
        r"4x4 matrix, got shape \(3, 3\)",
        **{**ok, "board_pose": {"T_base_from_board": np.eye(3).tolist()}},
    )
    skew = np.eye(4)
    skew[0, 1] = 0.5
    one_line_error(BadConfigError, "not a rotation", **{**ok, "board_pose": {"T_base_from_board": skew.tolist()}})
    one_line_error(BadConfigError, "not in", **{**ok, "board_pose": {**bp, "images": ["other.png"]}})
    one_line_error(
        BadConfigError, "missing fx", **{**ok, "intrinsics": {"fy": 1, "cx": 1, "cy": 1, "width": 2, "height": 2}}
    )
    he = {"mount": "ceiling", "poses": {"blank0.png": np.eye(4).tolist()}}
    one_line_error(BadConfigError, "'gripper' or 'world'", images=imgs, board="9x6", square=SQUARE, hand_eye=he)
    one_line_error(BadConfigError, "exactly one", images=imgs, board="9x6", square=SQUARE)
    # the board is in none of the images
    one_line_error(CalibrationError, r"found in 0 of the 2 images.*blank0.png \(no 9x6 board found\)", **ok)


def test_identical_views_cannot_give_intrinsics(scene, tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    img = scene.render(BOARD_ON_TABLE, BASE_FROM_CAM)
    for k in range(3):
        cv2.imwrite(str(imgs / f"{k}.png"), img)
    one_line_error(CalibrationError, "do not pin down", images=imgs, board="9x6", square=SQUARE,
                   board_pose={"T_base_from_board": BOARD_ON_TABLE.tolist()})  # fmt: skip


def test_cli_error_is_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "anyview", "calibrate", "--images", str(tmp_path / "none"), "--board", "9x6",
         "--square", "0.03", "--board-pose", "x.json", "--out", str(tmp_path / "o.json")],
        check=False, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"anyview: error: --images folder {tmp_path / 'none'} does not exist"]
    assert not (tmp_path / "o.json").exists()
