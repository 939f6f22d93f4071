"""Rung 0 of the diagnostic ladder: the privileged, simulator-only object poses (Task.object_state)
from the env through the store, the dataset, a state-only DP (encoder none) and closed-loop eval."""

import json
import shutil

import numpy as np
import pytest
import torch
import yaml
import zarr

from anyview import geometry as geo
from anyview.data.dataset import FreeViewDataset
from anyview.data.generate import generate
from anyview.data.merge import merge
from anyview.data.store import DATA, META, StoreError, StoreWriter, open_store, store_summary
from anyview.errors import BadConfigError
from anyview.evaluation import EvalConfig, evaluate
from anyview.evaluation.agents import privileged_obs
from anyview.nn.encoders import ObsEncoder, StateMLP
from anyview.policies import make_policy
from anyview.policies.base import PolicyConfig
from anyview.sim.env import FreeViewEnv
from anyview.train import TrainConfig, load_checkpoint, train

pytestmark = pytest.mark.usefixtures("one_thread")

TINY = {"image_size": 32, "state_embed_dim": 16, "down_dims": [16, 32, 64], "diffusion_step_embed_dim": 16,
        "n_groups": 4, "num_inference_steps": 3, "n_obs": 2, "encoder": "none", "privileged": True}  # fmt: skip


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("priv") / "s.zarr"
    generate("pick_cube", 2, path, image_size=32, workers=1, progress=False)
    return path


def _episodes(root) -> list[dict]:
    """Every episode of a store as StoreWriter.append takes it."""
    ends = root["meta/episode_ends"][:]
    out = []
    for e in range(len(ends)):
        a, b = (int(ends[e - 1]) if e else 0), int(ends[e])
        ep = {k: root[f"data/{k}"][a:b] for k in DATA}
        ep.update({k: root[f"meta/{k}"][e] for k in META})
        if "data/object_state" in root:
            ep["object_state"] = root["data/object_state"][a:b]
        out.append(ep)
    return out


def _old_style(store, path):
    """The store as an anyview from before data/object_state wrote it."""
    root = open_store(store)
    attrs = {k: v for k, v in root.attrs.items() if k not in ("schema_version", "object_state_dim")}
    w = StoreWriter.create(path, attrs)
    for ep in _episodes(root):
        ep.pop("object_state")
        w.append(ep)
    w.root.attrs["last_tried_seed"] = root.attrs["last_tried_seed"]
    return path


def test_object_state_is_the_cube_pose_from_the_simulator():
    env = FreeViewEnv("pick_cube", image_size=32, images=False)
    try:
        for seed in (3, 4):
            obs, _ = env.reset(seed)
            o = obs["object_state"]
            assert o.dtype == np.float32 and o.shape == (7,)
            body = env.scene.data.body(env.task.cube.root_body)  # the free joint's world pose
            world = geo.make_pose(geo.quat_to_mat(body.xquat), body.xpos)
            base = env.scene.base_from_world @ world
            np.testing.assert_allclose(o[:3], base[:3, 3], atol=1e-6)
            assert o[3] >= 0
            np.testing.assert_allclose(geo.quat_to_mat(o[3:7].astype(np.float64)), base[:3, :3], atol=1e-5)
            # The cube rests flat on the table, turned about z only.
            np.testing.assert_allclose(o[4:6], 0.0, atol=1e-5)
            assert obs["state"].shape == (9,)  # the robot state is unchanged
    finally:
        env.close()


def test_store_records_object_state(store):
    root = open_store(store)
    a = root["data/object_state"]
    assert str(a.dtype) == "float32" and a.shape == (root["data/state"].shape[0], 7)
    assert root.attrs["object_state_dim"] == 7
    assert store_summary(root)["object_state_dim"] == 7
    env = FreeViewEnv("pick_cube", image_size=32, images=False)
    try:  # the first row of each episode is the reset scene of its seed
        starts = np.concatenate([[0], root["meta/episode_ends"][:-1]])
        for s, seed in zip(starts, root["meta/seed"][:]):
            obs, _ = env.reset(int(seed))
            np.testing.assert_array_equal(a[int(s)], obs["object_state"])
    finally:
        env.close()


def test_merge_of_two_shards_carries_object_state(store, tmp_path):
    root = open_store(store)
    attrs = {k: v for k, v in root.attrs.items() if k != "schema_version"}
    eps = _episodes(root)
    shards = []
    for i in range(2):  # shard i tried the seeds i, i+2, ... (the generator's striding)
        w = StoreWriter.create(tmp_path / f"s{i}.zarr", {**attrs, "shard": [i, 2]}, object_state_dim=7)
        for ep in eps:
            if int(ep["seed"]) % 2 == i:
                w.append(ep)
        w.root.attrs["last_tried_seed"] = int(root["meta/seed"][-1])
        shards.append(tmp_path / f"s{i}.zarr")
    merge(shards, tmp_path / "m.zarr", len(eps), progress=False)
    m = open_store(tmp_path / "m.zarr")
    assert m.attrs["object_state_dim"] == 7
    for key in ("data/object_state", "data/state", "data/rgb", "meta/seed", "meta/episode_ends"):
        np.testing.assert_array_equal(m[key][:], root[key][:])
    # A shard without it (resumed from an older store) does not merge with one that has it.
    _old_style(shards[1], tmp_path / "old1.zarr")
    with pytest.raises(StoreError, match="object_state"):
        merge([shards[0], tmp_path / "old1.zarr"], tmp_path / "bad.zarr", len(eps), progress=False)


def test_old_store_without_object_state_opens_and_reads_as_before(store, tmp_path):
    old = _old_style(store, tmp_path / "old.zarr")
    root = open_store(old)
    assert "data/object_state" not in root and "object_state_dim" not in root.attrs
    assert store_summary(root)["object_state_dim"] is None
    a, b = FreeViewDataset(old, n_obs=2, horizon=4), FreeViewDataset(store, n_obs=2, horizon=4)
    assert a.state.shape[1] == 9
    for k in ("state", "action", "rgb", "depth"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.normalizer.to_json() == b.normalizer.to_json()
    with pytest.raises(BadConfigError, match="regenerate the store with this anyview"):
        FreeViewDataset(old, n_obs=2, horizon=4, privileged=True)


def test_resume_keeps_the_store_layout(store, tmp_path):
    # An old store resumed by this generator goes on without data/object_state (no mixing).
    old = _old_style(store, tmp_path / "old.zarr")
    generate("pick_cube", 3, old, image_size=32, workers=1, resume=True, progress=False)
    root = open_store(old)
    assert root["meta/episode_ends"].shape[0] == 3 and "data/object_state" not in root
    # A store with it is resumed only by a generator that writes the same width.
    with pytest.raises(StoreError, match="generate a new store"):
        StoreWriter.resume(store, {**root.attrs, "object_state_dim": 5})


def test_append_checks_object_state_before_writing(store, tmp_path):
    path = tmp_path / "c.zarr"
    shutil.copytree(store, path)
    w = StoreWriter(zarr.open_group(str(path), mode="r+"))
    ep = _episodes(w.root)[0]
    before = {k: w.root[k].shape for k in ("data/state", "data/rgb", "data/object_state", "meta/seed")}
    for bad, msg in ((ep["object_state"][:, :5], "shape"), (np.full_like(ep["object_state"], np.nan), "NaN")):
        with pytest.raises(StoreError, match=msg):
            w.append({**ep, "object_state": bad})
    with pytest.raises(StoreError, match="has no object_state"):
        w.append({k: v for k, v in ep.items() if k != "object_state"})
    assert {k: w.root[k].shape for k in before} == before
    open_store(path)


@pytest.mark.parametrize("corrupt, msg", [
    ("dtype", "has dtype"), ("rows", "rows"), ("nan", "NaN"), ("attr", "object_state_dim"), ("missing", "is missing"),
])  # fmt: skip
def test_open_store_validates_object_state(store, tmp_path, corrupt, msg):
    path = tmp_path / "c.zarr"
    shutil.copytree(store, path)
    root = zarr.open_group(str(path), mode="r+")
    v = root["data/object_state"][:]
    if corrupt in ("dtype", "rows", "missing"):
        del root["data/object_state"]
    if corrupt == "dtype":
        root.create_array("data/object_state", shape=v.shape, dtype="float64")[...] = v
    elif corrupt == "rows":
        root.create_array("data/object_state", shape=(len(v) + 1, 7), dtype="float32")[...] = np.concatenate([v, v[:1]])
    elif corrupt == "nan":
        v[3, 2] = np.nan
        root["data/object_state"][...] = v
    elif corrupt == "attr":
        root.attrs["object_state_dim"] = 6
    with pytest.raises(StoreError, match=msg):
        open_store(path)


def test_privileged_dataset_joins_the_object_state(store):
    plain = FreeViewDataset(store, n_obs=2, horizon=4)
    ds = FreeViewDataset(store, n_obs=2, horizon=4, privileged=True)
    assert ds.state.shape[1] == 16 and ds[5]["state"].shape == (2, 16)
    np.testing.assert_array_equal(ds.state[:, :9], plain.state)
    np.testing.assert_array_equal(ds.state[:, 9:], open_store(store)["data/object_state"][:])
    assert ds.normalizer.lo["state"].shape == (16,)
    np.testing.assert_array_equal(ds.normalizer.lo["state"][:9], plain.normalizer.lo["state"])


def test_state_only_encoder():
    enc = ObsEncoder(None, StateMLP(16, 8, 8), n_obs=3)
    assert enc.out_dim == 24
    state = torch.randn(2, 3, 16)
    out = enc({"state": state})  # no rgb / depth needed
    assert out.shape == (2, 24)
    torch.testing.assert_close(out, enc.state_mlp(state).flatten(1))
    pc = PolicyConfig.from_dict({**TINY, "state_dim": 16})
    policy = make_policy(pc, None)
    assert policy.obs_encoder.rgbd_encoder is None and policy.obs_encoder.out_dim == 2 * 16
    with pytest.raises(BadConfigError, match="for dp and fp"):
        make_policy(PolicyConfig.from_dict({**TINY, "policy": "bct"}), None)


def test_privileged_obs_checks_the_width():
    obs = {"state": np.zeros(9, np.float32), "object_state": np.ones(7, np.float32), "calib": np.zeros(7)}
    assert privileged_obs(obs, 16)["state"].tolist() == [0.0] * 9 + [1.0] * 7
    with pytest.raises(BadConfigError, match="16"):
        privileged_obs({**obs, "object_state": np.ones(14, np.float32)}, 16)


def _cfg(**policy) -> TrainConfig:
    return TrainConfig.from_dict({
        "batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 2, "val_fraction": 0.0,
        "policy": {**TINY, **policy},
    })  # fmt: skip


@pytest.mark.parametrize("policy", ["cal_dp", "bct"])
def test_train_refuses_privileged_for_other_policies(store, tmp_path, policy):
    with pytest.raises(BadConfigError, match="dp and fp"):
        train(policy, store, tmp_path / "run", _cfg(encoder="small_cnn"), progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.slow  # a privileged DP trained, then 4 episodes in one and two worker processes (~25 s): make test-slow, and CI, run it
def test_privileged_dp_trains_and_evaluates(store, tmp_path):
    run = tmp_path / "run"
    old = torch.get_num_threads()
    train("dp", store, run, _cfg(), progress=False)
    torch.set_num_threads(old)
    ck = load_checkpoint(run)
    pc = ck["policy_config"]
    assert pc["privileged"] is True and pc["encoder"] == "none" and pc["state_dim"] == 16
    assert yaml.safe_load((run / "config.yaml").read_text())["policy"]["state_dim"] == 16
    assert not any("rgbd" in k for k in ck["model"])
    kw = dict(episodes=2, seed=100_000, n_action_steps=8)
    one = evaluate(EvalConfig(str(run), "pick_cube", workers=1, **kw), tmp_path / "e1", progress=False)
    two = evaluate(EvalConfig(str(run), "pick_cube", workers=2, **kw), tmp_path / "e2", progress=False)
    assert one["privileged"] is True and one["aggregated"]["n_episodes"] == 2
    assert one["per_episode"] == two["per_episode"]  # each episode a pure function of its seed
    assert json.loads((tmp_path / "e1" / "eval_info.json").read_text())["per_episode"][0]["steps"] >= 1
    # A store without data/object_state cannot train it.
    old_store = _old_style(store, tmp_path / "old.zarr")
    with pytest.raises(BadConfigError, match="regenerate"):
        train("dp", old_store, tmp_path / "run2", _cfg(), progress=False)
