"""Background removal (paper Table 13): the workspace mask against geometry.py's conventions, the
colour filter, the one transform in training and evaluation, refusals, and the cluttered
pick_cube variant it is measured on."""

import numpy as np
import pytest
import torch

from anyview import geometry as geo
from anyview.cli import main as cli_main
from anyview.data.background import BackgroundRemoval, colour_mask, remove_background, workspace_mask
from anyview.errors import BadConfigError
from anyview.policies import PolicyConfig, make_policy
from anyview.sim.camera import Camera
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS

CLUTTER = "pick_cube_clutter"


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def clutter_env():
    env = FreeViewEnv(CLUTTER, image_size=64)
    yield env
    env.close()


def _t(x) -> torch.Tensor:
    return torch.from_numpy(np.asarray(x, np.float32))


def _frame(obs: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    rgb = torch.from_numpy(np.ascontiguousarray(obs["rgb"].transpose(2, 0, 1)))[None]
    depth = _t(geo.depth_from_mm(obs["depth"]))[None, None]
    return rgb, depth, _t(obs["intrinsics"])[None], _t(obs["calib"])[None]


# ---------------------------------------------------------------- the mask itself


def test_synthetic_depth_gives_exactly_the_known_split():
    """Per pixel, a depth along its ray that puts the point inside the box (a checkerboard of
    pixels) or well outside it: the mask must be exactly that pattern, through a tilted camera,
    with geometry.py's numpy back-projection as the reference. Invalid depths are removed."""
    cam = Camera(np.array([1.3, 0.4, 0.6]), np.array([0.55, 0.0, 0.0]), 40.0, 24, 20)
    lo, hi = np.array([0.3, -0.3, -0.11]), np.array([0.8, 0.3, 0.25])
    h, w = cam.height, cam.width
    zs = np.linspace(0.2, 3.0, 2801)  # 1 mm steps of z-depth
    want = np.zeros((h, w), bool)
    depth = np.zeros((h, w))
    shrink = 0.005  # keep every point 5 mm from the faces: float32 rounding cannot flip it
    base_from_cam = geo.pose_inv(cam.extrinsics)
    for v in range(h):
        for u in range(w):
            # Pixel (u, v)'s point at z-depth 1 in the base frame; z-depth z scales it from the eye.
            at_one = geo.transform_points(base_from_cam, geo.backproject([u, v], 1.0, cam.intrinsics))
            p = cam.position + (at_one - cam.position)[None] * zs[:, None]
            inside = np.all((p >= lo + shrink) & (p <= hi - shrink), axis=1)
            outside = ~np.all((p >= lo - shrink) & (p <= hi + shrink), axis=1)
            if (u + v) % 2 == 0 and inside.any():
                depth[v, u], want[v, u] = zs[inside][len(zs[inside]) // 2], True
            else:
                depth[v, u] = zs[outside][-1]  # the far end: beyond the box
    assert 0.2 < want.mean() < 0.5, "the camera should see the box over part of the image"
    depth[0, :3] = [0.0, np.nan, np.inf]  # no reading: removed whatever the pattern says
    want[0, :3] = False
    got = workspace_mask(_t(depth)[None, None], _t(cam.intrinsics)[None], _t(cam.calib)[None], lo, hi)
    assert got.shape == (1, 1, h, w) and got.dtype == torch.bool
    np.testing.assert_array_equal(got[0, 0].numpy(), want)


def test_remove_background_blanks_exactly_the_masked_pixels():
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(1, 256, (2, 3, 8, 8), dtype=torch.uint8, generator=g)
    depth = torch.rand(2, 1, 8, 8, generator=g) + 0.5
    calib = torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]] * 2)  # camera frame = base frame
    intr = torch.tensor([[8.0, 8.0, 3.5, 3.5]] * 2)
    lo, hi = (-1.0, -1.0, 0.0), (1.0, 1.0, 1.0)  # keeps depth <= 1 (every ray here is inside |x|,|y| <= 1)
    keep = depth <= 1.0
    out_rgb, out_depth = remove_background(rgb, depth, intr, calib, "workspace", lo, hi)
    assert torch.equal(out_rgb, torch.where(keep, rgb, 0)) and torch.equal(out_depth, torch.where(keep, depth, 0.0))
    assert 0 < keep.float().mean() < 1
    # The colour range names what to remove: pixels with every channel inside it.
    rgb[:, :, :2] = torch.tensor([10, 200, 10], dtype=torch.uint8).view(1, 3, 1, 1)  # a "green screen" band
    green = colour_mask(rgb, (0, 150, 0), (60, 255, 60))
    assert green[:, :, :2].all() and green.float().mean() < 0.5
    c_rgb, c_depth = remove_background(rgb, depth, intr, calib, "workspace+colour", lo, hi, (0, 150, 0), (60, 255, 60))
    both = keep & ~green
    assert torch.equal(c_rgb, torch.where(both, rgb, 0)) and torch.equal(c_depth, torch.where(both, depth, 0.0))
    r, d = remove_background(rgb, depth, intr, calib, "none")
    assert r is rgb and d is depth


def test_unknown_mode_and_unsupported_settings_are_refused(tmp_path, capsys):
    x = torch.zeros(1, 3, 4, 4, dtype=torch.uint8), torch.ones(1, 1, 4, 4), torch.ones(1, 4), torch.ones(1, 7)
    with pytest.raises(BadConfigError, match="unknown background removal mode 'sky'; valid modes: none, workspace"):
        remove_background(*x, "sky", (0, 0, 0), (1, 1, 1))
    box = {"bg_box_lo": [0.3, -0.3, -0.1], "bg_box_hi": [0.8, 0.3, 0.25]}
    bad = [
        ({"background_removal": "sky"}, "unknown background removal mode"),
        ({"background_removal": "workspace"}, "needs policy.bg_box_lo"),
        ({"background_removal": "workspace+colour", **box}, "needs policy.bg_colour_lo"),
        (
            {"background_removal": "workspace+colour", **box, "bg_colour_lo": [0, 0, 0], "bg_colour_hi": [300, 0, 0]},
            "0..255",
        ),
        ({"background_removal": "workspace", "bg_box_lo": [1, 0, 0], "bg_box_hi": [0, 1, 1]}, "below"),
        ({"policy": "dp3", "background_removal": "workspace", **box}, "not dp3"),
        ({"policy": "stn_dp", "background_removal": "workspace", **box}, "not stn_dp"),
    ]
    for kw, msg in bad:
        with pytest.raises(BadConfigError, match=msg):
            make_policy(PolicyConfig(**kw), None)
    # The CLI refuses an unknown mode with one line, before it reads the store.
    rc = cli_main(["train", "--policy", "dp", "--dataset", str(tmp_path / "none.zarr"), "--out", str(tmp_path / "r"),
                   "--background-removal", "sky"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "unknown background removal mode 'sky'" in err[0]
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------- on rendered frames


def _pixels_of(env: FreeViewEnv, bodies) -> np.ndarray:
    ids = set()
    for b in bodies:
        ids |= env.scene.geom_ids_of_body(b, visual_only=False)
    return np.isin(env.segmentation(), sorted(ids))


def test_mask_keeps_cube_and_gripper_and_removes_every_distractor(clutter_env):
    env = clutter_env
    ws = TASKS[CLUTTER].workspace
    cfg = PolicyConfig(background_removal="workspace", bg_box_lo=list(ws.lo), bg_box_hi=list(ws.hi))  # default margin
    remove = BackgroundRemoval.from_config(cfg)
    seen = 0
    for seed in range(4):
        obs, _ = env.reset(seed)
        rgb, depth, intr, calib = _frame(obs)
        out_rgb, out_depth = remove(rgb, depth, intr, calib)
        kept = (out_depth[0, 0] > 0).numpy()
        kp = env.task.key_points(env.scene)
        cube, grip = _pixels_of(env, kp["cube"].bodies), _pixels_of(env, kp["gripper"].bodies)
        clutter = _pixels_of(env, env.task.distractor_bodies())
        assert cube.sum() >= 3 and grip.sum() >= 20, f"seed {seed}: cube/gripper should be in view"
        assert kept[cube].all() and kept[grip].all(), f"seed {seed}: cube or gripper pixels removed"
        assert not kept[clutter].any(), f"seed {seed}: {kept[clutter].sum()} distractor pixels kept"
        assert (out_rgb[0].numpy()[:, ~kept] == 0).all()
        # The cube's key point projects onto a kept pixel (what a framing check would look at).
        uv, _ = geo.project_base_points(kp["cube"].position[None], obs["extrinsics"], obs["intrinsics"])
        u, v = np.rint(uv[0]).astype(int)
        assert kept[v, u]
        seen += int(clutter.sum())
    assert seen > 100, "the distractors should be visible to the cameras"


def test_clutter_is_pick_cube_with_a_seeded_background(clutter_env):
    env = clutter_env
    plain = FreeViewEnv("pick_cube", image_size=64)
    try:
        a0, _ = env.reset(5)
        env.reset(6)
        a1, _ = env.reset(5)
        np.testing.assert_array_equal(a0["rgb"], a1["rgb"])  # deterministic per seed, whatever ran before
        np.testing.assert_array_equal(a0["depth"], a1["depth"])
        b, _ = plain.reset(5)
        # Same camera, arm and cube as pick_cube's episode of that seed; only the background differs.
        np.testing.assert_array_equal(a0["calib"], b["calib"])
        np.testing.assert_array_equal(a0["state"], b["state"])
        np.testing.assert_allclose(env.task.cube_pos(env.scene), plain.task.cube_pos(plain.scene))
        assert env.task.colour == plain.task.colour
        # The framed default view shows mostly the table: the clutter covers ~11% of the picture.
        assert (a0["rgb"] != b["rgb"]).any(axis=-1).mean() > 0.05
        c, _ = env.reset(7)
        assert (c["rgb"] != a0["rgb"]).any(axis=-1).mean() > 0.05  # another seed, another room
        # Every distractor lies outside the workspace box grown by the mask's margin.
        ws = env.task.workspace
        for d in env.task.distractors:
            lo = d["center"] - [d["foot"], d["foot"], d["half_h"]]
            hi = d["center"] + [d["foot"], d["foot"], d["half_h"]]
            apart = (hi < np.asarray(ws.lo) - 0.01) | (lo > np.asarray(ws.hi) + 0.01)
            assert apart.any(), f"{d['body']} ({d['region']}) reaches into the workspace"
    finally:
        plain.close()


def test_expert_succeeds_on_clutter_exactly_as_on_pick_cube():
    """The distractors are visual only: the expert's whole episode is pick_cube's, state for state."""
    a, b = FreeViewEnv(CLUTTER, images=False), FreeViewEnv("pick_cube", images=False)
    try:
        for seed in (0, 3):
            runs = []
            for env in (a, b):
                obs, info = env.reset(seed)
                states, done = [obs["state"]], False
                while not done:
                    obs, _, term, trunc, info = env.step(env.expert.act(obs))
                    states.append(obs["state"])
                    done = term or trunc
                runs.append((np.array(states), info["success"]))
            assert runs[0][1], f"expert failed on {CLUTTER} seed {seed}"
            np.testing.assert_array_equal(runs[0][0], runs[1][0])
    finally:
        a.close()
        b.close()


# ---------------------------------------------------------------- one transform, train and eval


def test_training_sample_and_evaluation_agent_see_the_same_masked_frame(tmp_path):
    """A checkpoint trained with --background-removal workspace: the frame its RGB-D encoder gets
    from a training batch equals, bit for bit, the one it gets through the evaluation agent for
    the same episode's first observation; and the box came from the task with the checkpoint."""
    from anyview.data.dataset import FreeViewDataset
    from anyview.data.generate import generate
    from anyview.data.store import open_store
    from anyview.evaluation.agents import ChunkAgent
    from anyview.train import TrainConfig, load_checkpoint, load_policy, train

    store = tmp_path / "s.zarr"
    generate(CLUTTER, 1, store, image_size=32, workers=1, progress=False)
    cfg = TrainConfig.from_dict({
        "batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 1, "val_fraction": 0.0,
        "policy": {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2, "n_obs": 2,
                   "horizon": 8, "background_removal": "workspace"},
    })  # fmt: skip
    train("dp", store, tmp_path / "run", cfg, progress=False)
    pc = load_checkpoint(tmp_path / "run")["policy_config"]
    ws = TASKS[CLUTTER].workspace
    assert (pc["background_removal"], pc["bg_box_lo"], pc["bg_box_hi"]) == ("workspace", list(ws.lo), list(ws.hi))

    policy = load_policy(tmp_path / "run")
    seen: list[tuple[torch.Tensor, torch.Tensor]] = []
    policy.obs_encoder.rgbd_encoder.register_forward_pre_hook(
        lambda m, args: seen.append((args[0].clone(), args[1].clone()))
    )
    ds = FreeViewDataset(store, n_obs=2, horizon=8, normalizer=policy.normalizer)
    item = ds[0]  # anchored at frame 0: both history frames are the first observation
    policy.compute_loss({k: v[None] for k, v in item.items()})
    train_rgb, train_depth = seen[-1]

    env = FreeViewEnv(CLUTTER, image_size=32)
    try:
        seed = int(open_store(store)["meta/seed"][0])
        obs, _ = env.reset(seed)
        np.testing.assert_array_equal(obs["rgb"], ds.rgb[0])  # the same raw frame in both paths
        agent = ChunkAgent(policy, n_obs=2, n_action_steps=8)
        agent.reset(seed, env)
        agent.act(obs)
    finally:
        env.close()
    eval_rgb, eval_depth = seen[-1]
    assert torch.equal(train_rgb[-1], eval_rgb[-1]) and torch.equal(train_depth[-1], eval_depth[-1])
    removed = train_depth[-1, 0] == 0
    raw = torch.from_numpy(ds.rgb[0].transpose(2, 0, 1))
    # The framed default view is mostly table and workspace: about a quarter of it is background.
    assert 0.1 < removed.float().mean() < 0.95, "the mask should remove the background, not everything"
    assert (train_rgb[-1][:, removed] == 0).all() and torch.equal(train_rgb[-1][:, ~removed], raw[:, ~removed])
