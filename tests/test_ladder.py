"""The diagnostic ladder's pieces: the one-camera ``fixed`` view space, one-line errors for
mistyped overrides, and the offline probes that screen a recipe without rollouts."""


import numpy as np
import pytest
import torch
import yaml
from cli_inprocess import anyview
from store_cache import generate as cached_generate

from anyview.errors import BadConfigError
from anyview.sim.tasks import make_task, task_names


@pytest.mark.parametrize("name", task_names())
def test_fixed_view_space_is_one_camera_at_the_default_box_centre(name):
    spaces = make_task(name).spaces()
    fixed, default = spaces["fixed"], spaces["default"]
    cams = [fixed.sample(np.random.default_rng(s), 64, 64) for s in range(5)]
    for c in cams:
        np.testing.assert_array_equal(c.position, default.boxes[0].center)
        np.testing.assert_array_equal(c.target, np.asarray(default.target))
        assert c.fovy == pytest.approx(np.mean(default.fovy))
        np.testing.assert_array_equal(c.extrinsics, cams[0].extrinsics)
    fixed.validate(make_task(name).workspace)


def test_fixed_view_is_the_stn_canonical_camera():
    from anyview.data.generate import canonical_camera
    from anyview.sim.env import FreeViewEnv

    env = FreeViewEnv("lift_cube", image_size=32, view_space="fixed", images=False)
    try:
        obs, _ = env.reset(3)
        np.testing.assert_allclose(obs["extrinsics"], canonical_camera(env).extrinsics, atol=1e-6)
        obs2, _ = env.reset(4)  # another seed: the same camera
        np.testing.assert_array_equal(obs["extrinsics"], obs2["extrinsics"])
    finally:
        env.close()


@pytest.mark.parametrize(
    "override, key",
    [("lr=abc", "lr"), ("epochs=2.5", "epochs"), ("ema=3", "ema"), ("policy.crop=big", "policy.crop"),
     ("policy.down_dims=5", "policy.down_dims"), ("policy.n_obs=two", "policy.n_obs")],
)  # fmt: skip
def test_mistyped_override_names_key_and_type(override, key):
    from anyview.train import TrainConfig, apply_overrides, load_preset

    with pytest.raises(BadConfigError, match=f"config key {key} expects"):
        TrainConfig.from_dict(apply_overrides(load_preset("cpu"), [override]))


def test_float_overrides_without_a_dot_are_floats():
    from anyview.train import TrainConfig, apply_overrides, load_preset

    cfg = TrainConfig.from_dict(apply_overrides(load_preset("cpu"), ["lr=1e-4", "policy.crop=56"]))
    assert cfg.lr == 1e-4 and cfg.policy.crop == 56


def test_cli_mistyped_override_is_one_line(tmp_path):
    r = anyview("train", "--policy", "dp", "--dataset", tmp_path / "none.zarr", "--out", tmp_path / "run", "lr=abc")
    assert r.returncode != 0
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "lr expects float" in err[0], r.stderr
    assert not (tmp_path / "run").exists()


def test_linear_probe_finds_a_linear_target_and_not_noise():
    from anyview.evaluation.probes import linear_probe

    rng = np.random.default_rng(0)
    feats = rng.normal(size=(200, 16))
    target = feats[:, :3] @ rng.normal(size=(3, 3)) * 0.05
    good = linear_probe(feats, target)
    bad = linear_probe(rng.normal(size=(200, 16)), target)
    assert good["linear_probe_mean_mm"] < 0.1 * good["predict_mean_mm"] and good["linear_probe_r2"] > 0.95
    assert bad["linear_probe_mean_mm"] > 0.9 * bad["predict_mean_mm"]


def test_grasp_steps_find_the_first_closing_action():
    from types import SimpleNamespace

    from anyview.evaluation.probes import grasp_steps

    a = np.zeros((10, 9), np.float32)
    a[:, 7], a[:, 8] = 0.04, -0.04
    a[6:, 7:9] = 0.0  # fingers close from step 6 of episode 0; episode 1 never closes
    ds = SimpleNamespace(action=a, ep_start=np.array([0, 8]), ep_end=np.array([8, 10]))
    a[8:, 7], a[8:, 8] = 0.04, -0.04
    assert grasp_steps(ds).tolist() == [6, -1]


@pytest.mark.slow  # 10 push_stick episodes generated, a training and the probes (~22 s): make test-slow, and CI, run it
def test_probes_on_a_task_without_a_grasp_probe_the_first_object(tmp_path):
    """push_stick's expert never closes the fingers: the linear probe falls back to the first
    task object's starting position instead of refusing for want of grasp episodes."""
    from anyview.data.generate import generate
    from anyview.data.store import open_store
    from anyview.evaluation.probes import probe
    from anyview.train import TrainConfig, train

    store = tmp_path / "s.zarr"
    generate("push_stick", 10, store, image_size=32, workers=1, progress=False)  # the 5-fold probe needs 10, the run 2 held out
    policy = {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
              "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2, "n_obs": 2,
              "n_obs_images": 1, "horizon": 8}  # fmt: skip
    cfg = {"batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 2, "val_fraction": 0.2}
    old = torch.get_num_threads()
    train("dp", store, tmp_path / "dp", TrainConfig.from_dict({**cfg, "policy": policy}), progress=False)
    torch.set_num_threads(old)
    r = probe(tmp_path / "dp")
    assert r["grasp_windows"] == 0 and r["linear_probe_target"] == "first object"
    assert np.isfinite(r["linear_probe_mean_mm"]) and r["linear_probe_mean_mm"] > 0
    # the target is metres in the base frame: its spread is the objects' placement spread (cm, not m)
    objs = np.asarray(open_store(store)["data/object_state"][:])[:, :3]
    assert 1 < r["predict_mean_mm"] < 1000 * np.ptp(objs, axis=0).max()


def test_swap_probe_sees_a_policy_that_reads_its_images():
    """A toy policy whose chunk is the mean image brightness: swapping images changes its error,
    freezing the history does not (it has no state input)."""
    from types import SimpleNamespace

    from anyview.evaluation.probes import swap_probe, twin_probe

    class Ds:
        def __init__(self, calib_level: bool = False):
            self.calib_level = calib_level  # the calibration carries the episode's level too
            self.ep_start, self.ep_end = np.array([0, 5]), np.array([5, 10])
            self.frame_episode = np.repeat([0, 1], 5)

        def __len__(self):
            return 10

        def __getitem__(self, t):
            e = int(self.frame_episode[t])
            level = 0.1 * (e + 1)
            return {"rgb": torch.full((2, 3, 4, 4), 100 * (e + 1), dtype=torch.uint8), "depth": torch.zeros(2, 1, 4, 4),
                    "state": torch.zeros(2, 9), "action": torch.full((4, 9), level),
                    "calib": torch.full((7,), level if self.calib_level else 0.0)}  # fmt: skip

    ident = SimpleNamespace(normalize=lambda k, x: x, unnormalize=lambda k, x: x)

    class ImagePolicy:
        normalizer = ident

        def predict_action(self, obs, generator=None):
            lvl = obs["rgb"][:, -1].float().mean((1, 2, 3)) / 1000.0
            return lvl[:, None, None].expand(-1, 4, 9)

    r = swap_probe(ImagePolicy(), Ds())
    assert r["true_median_mm"] < 1e-3 and r["swapped_median_mm"] > 100 and r["frozen_median_mm"] < 1e-3
    assert "calib_swap_ratio_median" not in r  # it is not told a calibration

    class CalibPolicy:  # a cal_dp whose chunk is its calibration's first number
        normalizer = ident
        config = SimpleNamespace(policy="cal_dp", cal_mode="standard")

        def predict_action(self, obs, generator=None):
            return obs["calib"][:, :1, None].expand(-1, 4, 9)

    r = swap_probe(CalibPolicy(), Ds(calib_level=True))
    assert r["true_median_mm"] < 1e-3 and r["calib_swapped_median_mm"] > 100 and r["swapped_median_mm"] < 1e-3

    class TwinDs(Ds):  # the object sits where the episode's calibration says
        def __getitem__(self, t):
            item = super().__getitem__(t)
            return dict(item, object_base=item["calib"][:3])

    class TwinPolicy:  # a twin head that reads the object off the calibration
        config = SimpleNamespace(num_train_timesteps=10)

        def twin_objects(self, batch, t=0):
            return batch["calib"][:, :3]

    r = twin_probe(TwinPolicy(), TwinDs(calib_level=True))
    assert r["twin_true_median_mm"] < 1e-3 and r["twin_calib_swapped_median_mm"] > 1.0


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("aux") / "s.zarr"
    cached_generate("pick_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


def test_object_target_is_the_cube_in_the_camera_frame(small_store):
    from anyview import geometry as geo
    from anyview.data.dataset import FreeViewDataset
    from anyview.data.store import open_store

    ds = FreeViewDataset(small_store, n_obs=2, horizon=4, object_target=True)
    root = open_store(small_store)
    cube = root["data/object_state"][0, :3]
    ext = root["meta/extrinsics"][0]
    item = ds[0]
    np.testing.assert_allclose(item["object_cam"].numpy() / 10.0, ext[:3, :3] @ cube + ext[:3, 3], atol=1e-5)
    # It is where the image shows the cube: it projects through the intrinsics onto the cube's pixel.
    uv, z = geo.project_base_points(cube[None].astype(np.float64), ext, root["meta/intrinsics"][0])
    assert z[0] == pytest.approx(item["object_cam"][2].item() / 10.0, abs=1e-4)
    # The base-frame target is the same point before the extrinsics.
    np.testing.assert_allclose(item["object_base"].numpy() / 10.0, cube, atol=1e-6)


def test_aux_object_frame_picks_the_target_and_pm_dp_predicts_in_the_base_frame(small_store):
    from policy_helpers import fit_one_batch

    from anyview.data.dataset import FreeViewDataset
    from anyview.data.store import open_store
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig

    small = dict(n_obs=2, n_obs_images=2, horizon=4, image_size=32, down_dims=(16, 32), encoder_dim=32,
                 state_embed_dim=16, diffusion_step_embed_dim=16, aux_object_weight=1.0)  # fmt: skip
    ds = FreeViewDataset(small_store, n_obs=2, horizon=4, object_target=True)
    assert make_policy(PolicyConfig(**small), ds.normalizer).aux_key == "object_cam"  # auto: DP sees the camera frame
    assert make_policy(PolicyConfig(**small, aux_object_frame="base"), ds.normalizer).aux_key == "object_base"
    with pytest.raises(BadConfigError, match="aux_object_frame"):
        make_policy(PolicyConfig(**small, aux_object_frame="world"), ds.normalizer)
    ws = open_store(small_store).attrs
    assert ws.get("task") == "pick_cube"
    box = {"pm_box_lo": [0.3, -0.3, -0.12], "pm_box_hi": [0.8, 0.3, 0.25]}
    torch.manual_seed(0)
    pm = make_policy(PolicyConfig(**small, policy="pm_dp", extra=box), ds.normalizer)
    assert pm.aux_key == "object_base" and pm.aux_head is not None  # auto: pm_dp's features are base-frame points
    batch = {k: torch.stack([ds[i][k] for i in range(16)]) for k in ds[0]}
    losses = fit_one_batch(pm, batch, steps=30, lr=3e-3)
    assert losses[-1] < 0.5 * losses[0]


def test_aux_object_head_trains_and_off_means_no_head(small_store):
    from policy_helpers import fit_one_batch

    from anyview.data.dataset import FreeViewDataset
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig

    cfg = PolicyConfig(n_obs=2, n_obs_images=2, horizon=4, image_size=32, down_dims=(16, 32), encoder_dim=32,
                       state_embed_dim=16, diffusion_step_embed_dim=16, aux_object_weight=1.0)  # fmt: skip
    ds = FreeViewDataset(small_store, n_obs=2, horizon=4, object_target=True)
    batch = {k: torch.stack([ds[i][k] for i in range(16)]) for k in ds[0]}
    torch.manual_seed(0)
    policy = make_policy(cfg, ds.normalizer)
    assert policy.aux_head is not None
    losses = fit_one_batch(policy, batch, steps=30, lr=3e-3)
    assert losses[-1] < 0.5 * losses[0]
    import copy

    copy.deepcopy(policy)  # the EMA copies a trained model: no graph may be left on it
    plain = make_policy(PolicyConfig(**{**cfg.to_dict(), "aux_object_weight": 0.0, "down_dims": (16, 32)}), ds.normalizer)
    assert plain.aux_head is None and not any(k.startswith("aux_head") for k in plain.state_dict())


def test_preset_aux_loss_is_off_where_it_cannot_apply(small_store, capsys):
    from anyview.train import TrainConfig, _aux_for, apply_overrides, load_preset

    cfg = TrainConfig.from_dict(apply_overrides(load_preset("cpu"), []))
    assert cfg.policy.aux_demo_weight > 0 and cfg.policy.aux_object_weight == 0  # the recipe: no sim-only label
    for name in ("dp", "pm_dp", "dp3", "cal_dp"):
        got = _aux_for(cfg, name, small_store).policy
        assert got.aux_demo_weight == cfg.policy.aux_demo_weight and got.aux_demo_dim == 3, name
    assert _aux_for(cfg, "bct", small_store).policy.aux_demo_weight == 0.0
    state_only = TrainConfig.from_dict(apply_overrides(load_preset("cpu"), ["policy.encoder=none"]))
    assert _aux_for(state_only, "dp", small_store).policy.aux_demo_weight == 0.0
    assert capsys.readouterr().out.count("note: policy.aux_demo_weight") == 2
    two = TrainConfig.from_dict(apply_overrides(load_preset("cpu"), ["policy.aux_demo_target=next_event+ahead16"]))
    assert _aux_for(two, "pm_dp", small_store).policy.aux_demo_dim == 6
    # The sim-only head, asked for by name, applies where the store has object poses, as before.
    sim = TrainConfig.from_dict(apply_overrides(load_preset("cpu"), ["policy.aux_object_weight=1"]))
    assert _aux_for(sim, "dp", small_store).policy.aux_object_weight == 1.0
    assert _aux_for(sim, "bct", small_store).policy.aux_object_weight == 0.0
    for bad, match in (("policy.aux_object_weight=-1", ">= 0"), ("policy.aux_demo_weight=-1", ">= 0"),
                       ("policy.aux_demo_target=grasp", "unknown component"), ("policy.aux_demo_target=end+end", "twice")):  # fmt: skip
        with pytest.raises(BadConfigError, match=match):
            _aux_for(TrainConfig.from_dict(apply_overrides(load_preset("cpu"), [bad])), "dp", small_store)


def test_aux_objects_all_predicts_every_task_object_and_first_only_the_first(tmp_path):
    """strike_ball has two key points (ball, hole): aux_objects=all asks for both, in the camera
    or base frame, and `anyview train` sizes the head from the store; first keeps the first."""
    from anyview.data.dataset import FreeViewDataset
    from anyview.data.generate import generate
    from anyview.data.store import open_store
    from anyview.train import TrainConfig, apply_overrides, load_preset, train

    store = tmp_path / "sb.zarr"
    generate("strike_ball", 2, store, image_size=32, workers=1, progress=False)
    root = open_store(store)
    objects = root["data/object_state"][:].reshape(-1, 2, 7)  # ball, hole: xyz + quaternion each
    ext = root["meta/extrinsics"][0]
    ds = FreeViewDataset(store, n_obs=2, horizon=4, object_target=True)
    item = ds[5]
    assert item["object_base"].shape == (6,) and item["object_cam"].shape == (6,)
    t = ds.indices(5)[0][-1]  # the newest observed frame, the one the target describes
    for k in range(2):
        p = objects[t, k, :3].astype(np.float64)
        np.testing.assert_allclose(item["object_base"][3 * k : 3 * k + 3].numpy() / 10.0, p, atol=1e-6)
        np.testing.assert_allclose(item["object_cam"][3 * k : 3 * k + 3].numpy() / 10.0, ext[:3, :3] @ p + ext[:3, 3], atol=1e-5)
    small = ["max_steps=2", "batch_size=8", "threads=1", "policy.image_size=32", "policy.crop=28", "policy.down_dims=[16,32]",
             "policy.encoder_dim=32", "policy.horizon=4", "policy.aux_object_weight=1"]  # fmt: skip
    dims = {}
    for which in ("all", "first"):
        cfg = TrainConfig.from_dict(apply_overrides(load_preset("cpu"), [*small, f"policy.aux_objects={which}"]))
        run = tmp_path / which
        train("dp", store, run, cfg, progress=False)
        dims[which] = yaml.safe_load((run / "config.yaml").read_text())["policy"]["aux_object_dim"]
    assert dims == {"all": 6, "first": 3}
    with pytest.raises(BadConfigError, match="aux_objects"):
        train("dp", store, tmp_path / "bad", TrainConfig.from_dict(apply_overrides(load_preset("cpu"), [*small, "policy.aux_objects=some"])))


def test_dp3_aux_head_predicts_the_objects_in_the_base_frame(small_store):
    from policy_helpers import fit_one_batch

    from anyview.data.dataset import FreeViewDataset
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig

    small = dict(policy="dp3", n_obs=2, n_obs_images=2, horizon=4, image_size=32, down_dims=(16, 32), state_embed_dim=16,
                 diffusion_step_embed_dim=16, dp3_n_points=64, dp3_point_dim=16)  # fmt: skip
    ds = FreeViewDataset(small_store, n_obs=2, horizon=4, object_target=True)
    batch = {k: torch.stack([ds[i][k] for i in range(16)]) for k in ds[0]}
    assert make_policy(PolicyConfig(**small), ds.normalizer).aux_head is None
    torch.manual_seed(0)
    dp3 = make_policy(PolicyConfig(**small, aux_object_weight=1.0), ds.normalizer)
    assert dp3.aux_key == "object_base" and dp3.aux_head is not None  # its cloud is in the base frame
    with torch.no_grad():
        total = dp3.compute_loss(batch, torch.Generator().manual_seed(0))
        head, dp3.aux_head = dp3.aux_head, None
        plain = dp3.compute_loss(batch, torch.Generator().manual_seed(0))  # the same noise, no aux term
        dp3.aux_head = head
    assert total > plain
    losses = fit_one_batch(dp3, batch, steps=30, lr=3e-3)
    assert losses[-1] < 0.5 * losses[0]
    with pytest.raises(BadConfigError, match="aux_object_frame"):
        make_policy(PolicyConfig(**small, aux_object_weight=1.0, aux_object_frame="world"), ds.normalizer)


def test_ladder_evaluates_the_development_or_the_test_seeds(tmp_path, monkeypatch):
    """benchmarks/ladder.py --split: dev evaluates from seed 100000 into eval/, test from 200000
    into test_eval/ (the test seeds, once a recipe is chosen); both publish their rows."""
    import importlib.util
    import json
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("ladder_cli", Path(__file__).parents[1] / "benchmarks" / "ladder.py")
    ladder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ladder)
    commands = []

    def fake_anyview(*args, log):  # records the command and leaves what the real one would
        commands.append(args)
        if args[0] == "train":
            out = Path(args[args.index("--out") + 1])
            (out / "checkpoints").mkdir(parents=True, exist_ok=True)
            (out / "checkpoints" / "last.pt").write_bytes(b"")
        elif args[0] == "eval":
            out, seed = Path(args[args.index("--out") + 1]), int(args[args.index("--seed") + 1])
            out.mkdir(parents=True)
            per = [{"seed": seed + i, "success": True} for i in range(2)]
            agg = {"pc_success": 100.0, "n_episodes": 2, "ci95_low": 34.2, "ci95_high": 100.0}
            (out / "eval_info.json").write_text(json.dumps({"aggregated": agg, "per_episode": per}))
        return 1.0

    monkeypatch.setattr(ladder, "anyview", fake_anyview)
    monkeypatch.setattr(ladder, "store", lambda out, task, *a: out / f"{task}.zarr")
    monkeypatch.setattr(ladder, "probes", lambda run, log: {})
    common = ["--task", "lift_cube", "--rung", "0", "--eval-episodes", "2", "--out", str(tmp_path / "o"),
              "--publish", str(tmp_path / "pub")]  # fmt: skip
    ladder.main(common)
    ladder.main([*common, "--split", "test"])
    evals = [c for c in commands if c[0] == "eval"]
    assert [c[c.index("--seed") + 1] for c in evals] == ["100000", "200000"]
    assert [Path(c[c.index("--out") + 1]).name for c in evals] == ["eval", "test_eval"]
    assert sum(c[0] == "train" for c in commands) == 1  # the second call reuses the trained run
    rows = json.loads((tmp_path / "pub" / "lift_cube" / "ladder.json").read_text())
    assert [(r["eval"], r["seeds"]) for r in rows] == [("eval", [100000, 100001]), ("test_eval", [200000, 200001])]
    assert (tmp_path / "pub" / "lift_cube" / "rung0_dp_privileged" / "test_eval" / "eval_info.json").exists()
