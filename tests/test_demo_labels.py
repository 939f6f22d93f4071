"""Issue 33: an auxiliary target read from the demonstrations alone (anyview.data.demo_targets),
the same for a simulated store and for its episodes exported and re-imported, a fallback for
stores without gripper events, no object pose read anywhere in training with the sim-only head
off, and eval_info.json's ``train_labels``."""

from pathlib import Path

import numpy as np
import pytest
from store_cache import generate as cached_generate

from anyview.data.dataset import FreeViewDataset
from anyview.data.demo_targets import demo_targets, gripper_events, parse_spec, target_dim
from anyview.data.importer import export_folder, import_folder
from anyview.data.store import has_object_state, open_store
from anyview.errors import BadConfigError
from anyview.policies.base import train_labels

OPEN, CLOSED = (0.04, -0.04), (0.0, 0.0)


def actions(n: int, closed_at: set[int]) -> np.ndarray:
    """[n, 9] actions whose tool point is (t, 10t, 100t) and fingers closed at ``closed_at``."""
    a = np.zeros((n, 9), np.float32)
    t = np.arange(n, dtype=np.float32)
    a[:, 0], a[:, 1], a[:, 2], a[:, 3] = t, 10 * t, 100 * t, 1.0
    for i in range(n):
        a[i, 7:9] = CLOSED if i in closed_at else OPEN
    return a


def test_next_event_is_the_tool_point_at_the_next_gripper_change_then_the_end_pose():
    # Episode 0: frames 0-7, closes at 3, opens at 6. Episode 1: frames 8-11, never closes.
    a = np.concatenate([actions(8, {3, 4, 5}), actions(4, set())])
    a[8:, :3] += 100  # another place
    ends = np.array([8, 12])
    got = demo_targets(a, ends, "next_event+end+ahead2")
    src_event = [3, 3, 3, 3, 6, 6, 6, 7]  # past the last event: the end pose
    np.testing.assert_array_equal(got[:8, 0:3], a[src_event, :3])
    np.testing.assert_array_equal(got[8:, 0:3], a[[11] * 4, :3])  # no events in it: its end pose
    np.testing.assert_array_equal(got[:8, 3:6], a[[7] * 8, :3])
    np.testing.assert_array_equal(got[:, 6:9], a[[2, 3, 4, 5, 6, 7, 7, 7, 10, 11, 11, 11], :3])  # clipped per episode
    assert list(gripper_events(np.abs(a[:, 7] - a[:, 8]) < 0.04, 0, 8)) == [3, 6]


def test_a_store_whose_gripper_never_moves_falls_back_to_the_end_pose():
    a = actions(6, set())
    np.testing.assert_array_equal(demo_targets(a, np.array([6]), "next_event"), demo_targets(a, np.array([6]), "end"))


def test_an_axis_component_is_the_point_5_cm_along_that_tool_axis_at_its_components_frame():
    from anyview import geometry as geo
    from anyview.data.demo_targets import AXIS_M

    a = actions(8, {3, 4, 5})
    yaw = np.linspace(-1.0, 1.0, 8)  # the tool turns about z, a different angle every frame
    a[:, 3:7] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    got = demo_targets(a, np.array([8]), "next_event+next_event@x+end@y")
    src = [3, 3, 3, 3, 6, 6, 6, 7]  # events at 3 (closes) and 6 (opens), then the end pose
    np.testing.assert_array_equal(got[:, 0:3], a[src, :3])
    x_axis = np.stack([np.cos(yaw), np.sin(yaw), 0 * yaw], 1)[src]
    np.testing.assert_allclose(got[:, 3:6], a[src, :3] + AXIS_M * x_axis, atol=1e-6)
    np.testing.assert_allclose(got[:, 6:9] - a[[7] * 8, :3], AXIS_M * geo.quat_to_mat(a[7, 3:7])[:, 1][None].repeat(8, 0), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(got[:, 3:6] - got[:, 0:3], axis=1), AXIS_M, rtol=1e-6)


def test_target_specs_are_checked():
    assert parse_spec("next_event+ahead16") == ["next_event", "ahead16"] and target_dim("end+ahead8+next_event") == 9
    assert parse_spec("next_event+next_event@x") == ["next_event", "next_event@x"] and target_dim("ahead4@z") == 3
    for bad in ("", "grasp", "next_event+", "ahead0", "end+end", "ahead-3", "next_event@w", "@x", "grasp@x", "end@x+end@x"):
        with pytest.raises(BadConfigError):
            parse_spec(bad)


def test_train_labels_name_every_sim_only_label():
    assert train_labels("pm_dp", {"aux_demo_weight": 1.0, "aux_object_weight": 0.0}) == "demonstrations"
    assert train_labels("pm_dp", {"aux_object_weight": 1.0}) == "sim_object_pose"
    assert train_labels("cal_dp", {"cal_aux_weight": 0.5}) == "sim_object_pose"
    assert train_labels("dp", {"privileged": True}) == "sim_object_pose"
    assert train_labels("stn_dp", {}) == "sim_canonical_view"
    assert train_labels("expert", {}) == "sim_state" and train_labels("random", {}) == "none"


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """A simulated pick_cube store and the same episodes through the recordings folder and back
    (the real-robot path: the folder has no object poses)."""
    root = tmp_path_factory.mktemp("labels")
    sim = root / "sim.zarr"
    cached_generate("pick_cube", 3, sim, image_size=32, workers=1, progress=False)
    imported = root / "imported.zarr"
    import_folder(export_folder(sim, root / "rec"), imported, progress=False)
    return sim, imported


def test_the_target_is_the_same_for_a_sim_store_and_its_export_and_import(stores):
    sim, imported = stores
    assert has_object_state(open_store(sim)) and not has_object_state(open_store(imported))
    spec = "next_event+ahead16"
    a = FreeViewDataset(sim, n_obs=2, demo_target=spec)
    b = FreeViewDataset(imported, n_obs=2, demo_target=spec)
    np.testing.assert_array_equal(a.demo_base, b.demo_base)
    np.testing.assert_array_equal(a.demo_cam, b.demo_cam)
    # Before the grasp, the next-event point is where the expert closed the fingers: on the cube.
    cube = open_store(sim)["data/object_state"][0, :3]
    assert np.linalg.norm(a.demo_base[0, :3] / 10.0 - cube) < 0.02
    # A subset of episodes (the training split) gets the rows of the whole store's targets.
    one = FreeViewDataset(imported, episodes=[1], n_obs=2, demo_target=spec)
    s, e = open_store(imported)["meta/episode_ends"][:2]
    np.testing.assert_array_equal(one.demo_base, b.demo_base[s:e])
    item, batch = one[3], one.batch([3])
    for key in ("demo_base", "demo_cam"):
        np.testing.assert_array_equal(item[key].numpy(), batch[key][0].numpy())


TINY = {"image_size": 32, "crop": 28, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32],
        "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2}  # fmt: skip


def test_the_real_robot_path_end_to_end_reads_no_simulator_label(stores, tmp_path):
    """generate -> export --format folder -> import -> train (the cpu preset's heads) -> eval in
    the simulator: training reads nothing the folder lacks, and eval_info.json says so."""
    from anyview.evaluation.runner import EvalConfig, evaluate
    from anyview.train import TrainConfig, apply_overrides, load_preset, train

    _, imported = stores
    preset = apply_overrides(load_preset("cpu"), [])
    cfg = TrainConfig.from_dict({**preset, "batch_size": 4, "max_steps": 2, "val_fraction": 0.0, "threads": 1,
                                 "policy": {**preset["policy"], **TINY}})  # fmt: skip
    assert cfg.policy.aux_demo_weight > 0 and cfg.policy.aux_object_weight == 0
    run = tmp_path / "run"
    result = train("pm_dp", imported, run, cfg, progress=False)
    assert result["steps"] == 2
    info = evaluate(EvalConfig(str(run), "pick_cube", episodes=1, workers=1), tmp_path / "eval", progress=False)
    assert info["train_labels"] == "demonstrations" and info["aggregated"]["n_episodes"] == 1
    # The sim-only head, asked for by name on that store, is refused before anything is written.
    sim_only = TrainConfig.from_dict({**cfg.to_dict(), "policy": {**cfg.policy.to_dict(), "aux_object_weight": 1.0}})
    with pytest.raises(BadConfigError, match="simulator-only object head"):
        train("pm_dp", imported, tmp_path / "refused", sim_only, progress=False)
    assert not Path(tmp_path / "refused").exists()


def test_a_sim_label_run_says_so(stores, tmp_path):
    from anyview.evaluation.runner import describe_checkpoint
    from anyview.train import TrainConfig, train

    sim, _ = stores
    cfg = TrainConfig.from_dict({"batch_size": 4, "max_steps": 1, "val_fraction": 0.0, "threads": 1,
                                 "policy": {**TINY, "aux_object_weight": 1.0}})  # fmt: skip
    train("dp", sim, tmp_path / "run", cfg, progress=False)
    assert describe_checkpoint(str(tmp_path / "run"))["train_labels"] == "sim_object_pose"


def test_a_sim_store_without_its_object_poses_trains_on_the_preset(stores, tmp_path):
    """The cpu preset's heads read no object pose: a simulated store with data/object_state
    removed trains a step of DP and of pm_dp as it is."""
    import shutil

    import zarr

    from anyview.train import TrainConfig, apply_overrides, load_preset, train

    sim, _ = stores
    bare = tmp_path / "bare.zarr"
    shutil.copytree(sim, bare)
    root = zarr.open_group(str(bare), mode="a")
    del root["data/object_state"]
    del root.attrs["object_state_dim"]
    assert not has_object_state(open_store(bare))
    preset = apply_overrides(load_preset("cpu"), [])
    cfg = TrainConfig.from_dict({**preset, "batch_size": 4, "max_steps": 1, "val_fraction": 0.0, "threads": 1,
                                 "policy": {**preset["policy"], **TINY}})  # fmt: skip
    for name in ("dp", "pm_dp"):
        assert train(name, bare, tmp_path / name, cfg, progress=False)["steps"] == 1


def test_next_turn_is_the_tool_point_at_the_paths_next_corner_then_the_end_pose():
    from anyview.data.demo_targets import path_corners

    # An L with a hold at the corner: (0,0,0) -> (0.3,0,0) (held 2 frames) -> (0.3,0.2,0), 3 cm steps,
    # with 3 mm of jitter that no tolerance of 2 cm calls a corner.
    leg1 = np.stack([np.linspace(0, 0.3, 11), np.zeros(11), np.zeros(11)], 1)
    leg2 = np.stack([np.full(7, 0.3), np.linspace(0, 0.2, 7)[1:].tolist() + [0.2], np.zeros(7)], 1)
    path = np.concatenate([leg1, leg1[-1:], leg2])
    path[1:-1, 2] += 0.003 * np.sin(np.arange(len(path) - 2))
    a = np.zeros((len(path) + 3, 9), np.float32)
    a[: len(path), :3] = path
    a[len(path) :, :3] = [[1, 1, 0], [1, 1, 0.5], [1, 1, 1]]  # episode 2: a straight line up, no corner
    a[:, 3] = 1.0
    ends = np.array([len(path), len(path) + 3])
    corner = int(path_corners(path.astype(np.float64))[0])
    assert list(path_corners(path.astype(np.float64))) == [corner] and corner in (10, 11)  # the corner, once
    got = demo_targets(a, ends, "next_turn")
    np.testing.assert_array_equal(got[:corner, :3], np.repeat(a[[corner], :3], corner, 0))  # before it: the corner
    np.testing.assert_array_equal(got[corner : len(path)], np.repeat(a[[len(path) - 1], :3], len(path) - corner, 0))
    np.testing.assert_array_equal(got[len(path) :], np.repeat(a[[-1], :3], 3, 0))  # no corner: the end pose
    assert parse_spec("next_turn+next_turn@z") == ["next_turn", "next_turn@z"]


def test_next_turn_names_plan_paths_gaps_from_its_demonstrations(tmp_path):
    # plan_path's expert turns before and after each gap: the corners' x are the gaps' centres.
    from anyview.sim.env import FreeViewEnv
    from anyview.sim.tasks.plan_path import SIDE_Y

    env = FreeViewEnv("plan_path", image_size=32, images=False)
    try:
        obs, _ = env.reset(3)
        gaps = tuple(env.task.gaps)
        acts, done = [], False
        while not done:
            act = env.expert.act(obs)
            acts.append(act)
            obs, _, term, trunc, _ = env.step(act)
            done = term or trunc
    finally:
        env.close()
    a = np.asarray(acts, np.float64)
    got = demo_targets(a, np.array([len(a)]), "next_turn")
    corners = {tuple(np.round(p, 3)) for p in got[:, :3]}
    for g, y in ((gaps[0], -SIDE_Y), (gaps[0], 0.0), (gaps[1], 0.0), (gaps[1], SIDE_Y)):
        assert any(abs(c[0] - g) < 0.005 and abs(c[1] - y) < 0.005 for c in corners), (g, y, sorted(corners))
