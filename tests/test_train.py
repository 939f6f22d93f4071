"""Training: exact resume, NaN stops with the last good checkpoint intact, two stages for
Cal. DP with the frozen parts untouched, and a policy rebuilt from its checkpoint alone."""

import json

import numpy as np
import pytest
import torch
import yaml
from store_cache import generate as cached_generate

from anyview.train import TrainConfig, TrainingError, load_checkpoint, load_policy, train

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("tr") / "t.zarr"
    cached_generate("lift_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


def tiny(**kw) -> TrainConfig:
    d = {
        "batch_size": 8, "lr": 1e-3, "epochs": 2, "stage2_epochs": 1, "warmup_steps": 2, "log_every": 3,
        "checkpoint_every": 1000, "val_fraction": 0.0, "max_steps": 9,
        "policy": {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 4},
    }  # fmt: skip
    d.update(kw)
    return TrainConfig.from_dict(d)


def weights(path):
    return load_checkpoint(path)["model"]


def test_resumed_run_equals_uninterrupted_run(store, tmp_path):
    full = train("dp", store, tmp_path / "full", tiny(), progress=False)

    class Stop(Exception):
        pass

    import anyview.train as T

    real = T.train_stage

    def interrupted(*a, **kw):
        def stop(step):
            if step == 6:  # a checkpoint was written at step 6 (log_every=3)
                raise Stop

        return real(*a, on_step=stop, **kw)

    T.train_stage = interrupted
    try:
        with pytest.raises(Stop):
            train("dp", store, tmp_path / "cut", tiny(), progress=False)
    finally:
        T.train_stage = real
    assert load_checkpoint(tmp_path / "cut/checkpoints/last.pt")["step"] == 6
    train("dp", store, tmp_path / "cut", tiny(), progress=False)  # the same command again resumes
    a, b = weights(full["checkpoint"]), weights(tmp_path / "cut/checkpoints/last.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    recs = [json.loads(x) for x in (tmp_path / "cut/metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [3, 6, 9]
    assert (tmp_path / "cut/loss_curve.png").stat().st_size > 1000 and (tmp_path / "cut/metrics.csv").exists()


def test_nan_loss_stops_with_last_good_checkpoint(store, tmp_path, monkeypatch):
    from anyview.policies.dp.modeling import DiffusionPolicy

    real = DiffusionPolicy.compute_loss
    calls = {"n": 0}

    def flaky(self, batch):
        calls["n"] += 1
        loss = real(self, batch)
        return loss * float("nan") if calls["n"] == 5 else loss

    monkeypatch.setattr(DiffusionPolicy, "compute_loss", flaky)
    with pytest.raises(TrainingError, match="loss became nan at step 5.*last.pt"):
        train("dp", store, tmp_path / "nan", tiny(), progress=False)
    ck = load_checkpoint(tmp_path / "nan/checkpoints/last.pt")
    assert ck["step"] == 3 and all(torch.isfinite(v).all() for v in ck["model"].values() if v.is_floating_point())


def test_two_stages_freeze_and_rebuild(store, tmp_path):
    r = train("cal_dp", store, tmp_path / "cal", tiny(), progress=False)
    s1 = weights(tmp_path / "cal/stage1/checkpoints/last.pt")
    s2 = weights(r["checkpoint"])
    pol = load_policy(r["checkpoint"], use_ema=False)
    pol.start_stage2()  # which parameters stage 2 freezes (a rebuilt module starts all trainable)
    frozen = {n for n, p in pol.named_parameters() if n in s1 and not _trainable_name(pol, n)}
    assert frozen, "stage 2 froze nothing"
    for n in frozen:
        assert torch.equal(s1[n], s2[n]), f"frozen parameter {n} changed in stage 2"
    changed = [n for n in s2 if n not in s1 or not torch.equal(s1[n], s2[n])]
    assert changed, "stage 2 trained nothing"
    # the checkpoint alone rebuilds a working policy that returns base-frame actions
    obs = {
        "rgb": torch.zeros(2, 8, 3, 32, 32, dtype=torch.uint8),
        "depth": torch.ones(2, 8, 1, 32, 32),
        "state": torch.tensor(pol.normalizer.lo["state"]).repeat(2, 8, 1),
        "calib": torch.zeros(2, 7),
    }
    a = pol.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert a.shape == (2, 8, 9) and torch.isfinite(a).all()
    lo, hi = pol.normalizer.lo["action"], pol.normalizer.hi["action"]
    span = hi - lo
    assert np.all(a.numpy() >= lo - 0.5 * span - 1e-3) and np.all(a.numpy() <= hi + 0.5 * span + 1e-3)


def _trainable_name(policy, name):
    trainable = {id(p) for p in policy.trainable_parameters()} if hasattr(policy, "trainable_parameters") else set()
    return id(dict(policy.named_parameters())[name]) in trainable


def test_init_from_a_trained_dp(store, tmp_path):
    dp = train("dp", store, tmp_path / "dp", tiny(), progress=False)
    r = train("cal_dp", store, tmp_path / "cal2", tiny(), init=tmp_path / "dp", progress=False)
    assert not (tmp_path / "cal2/stage1").exists() and load_checkpoint(r["checkpoint"])["step"] > 0
    # the same store for both stages: stage 1 saw every scene seed stage 2 trains on
    n = len(load_checkpoint(r["checkpoint"])["data"]["seeds"])
    assert yaml.safe_load((tmp_path / "cal2/config.yaml").read_text())["init_shared_seeds"] == n > 0
    with pytest.raises(TrainingError, match="needs a trained fp"):
        train("cal_fp", store, tmp_path / "calfp", tiny(), init=dp["checkpoint"], progress=False)


def test_bad_inputs(store, tmp_path):
    from anyview.errors import BadConfigError, UnknownNameError

    with pytest.raises(UnknownNameError, match="valid policys|valid policies|dp"):
        train("nope", store, tmp_path / "x", tiny(), progress=False)
    with pytest.raises(BadConfigError, match="image_size=64"):
        train("dp", store, tmp_path / "y", tiny(policy={"image_size": 64}), progress=False)
    with pytest.raises(BadConfigError, match="unknown training config keys"):
        TrainConfig.from_dict({"learning_rate": 1})


def test_evaluating_and_serving_a_policy_import_no_trainer(store, tmp_path):
    """Loading lives in anyview.policies.loading: a robot-side server or the evaluator, loading
    and describing a trained policy, never imports anyview.train (issue 38)."""
    import subprocess
    import sys

    train("dp", store, tmp_path / "run", tiny(max_steps=1), progress=False)
    code = (
        "import sys\n"
        "from anyview.evaluation.runner import describe_checkpoint\n"
        "from anyview.policies.loading import load_policy\n"
        "import anyview.serve.session, anyview.serve.server, anyview.evaluation.probes, anyview.release\n"
        f"describe_checkpoint({str(tmp_path / 'run')!r}); load_policy({str(tmp_path / 'run')!r})\n"
        "assert 'anyview.train' not in sys.modules, 'the trainer was imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
