"""`anyview release`: a run packed into a folder that loads as a checkpoint, with the EMA weights
alone (rounded to float16 by default), its provenance, and clear refusals of bad input."""

import json
from pathlib import Path

import pytest
import torch
from cli_inprocess import anyview
from store_cache import generate as cached_generate

from anyview.errors import AnyviewError
from anyview.release import make_release
from anyview.train import TrainConfig, load_checkpoint, load_policy, train

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("rel")
    cached_generate("lift_cube", 2, root / "t.zarr", image_size=32, workers=1, progress=False)
    cfg = TrainConfig.from_dict({
        "batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 3, "val_fraction": 0.0,
        "policy": {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2, "n_obs": 2},
    })  # fmt: skip
    train("dp", root / "t.zarr", root / "run", cfg, progress=False)
    return root / "run"


def test_release_loads_as_the_runs_ema_policy_in_half_the_size(run, tmp_path):
    policy_file = make_release(run, tmp_path / "rel")
    ck, rel = load_checkpoint(run), load_checkpoint(tmp_path / "rel")  # a release folder is a checkpoint
    assert "optimizer" not in rel and rel["ema"] is None and rel["step"] == ck["step"] == 3
    assert rel["data"] == ck["data"]  # the evaluator still checks seeds against the training store
    ema = ck["ema"]["averaged_model"]
    for k, v in rel["model"].items():
        assert v.dtype == (torch.float16 if ema[k].is_floating_point() else ema[k].dtype)
        assert torch.equal(v, ema[k].to(v.dtype))
    meta = json.loads((tmp_path / "rel/release.json").read_text())
    assert meta["step"] == 3 and meta["dtype"] == "float16" and meta["policy"] == "dp" and meta["task"] == "lift_cube"
    assert (tmp_path / "rel/config.yaml").exists() and (tmp_path / "rel/loss_curve.png").exists()
    assert policy_file.stat().st_size < 0.4 * (run / "checkpoints/last.pt").stat().st_size
    # Loaded in float32, the released policy's weights are the EMA weights to float16 precision.
    a, b = load_policy(run), load_policy(tmp_path / "rel")
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
        assert q.dtype == p.dtype
        if p.is_floating_point():
            torch.testing.assert_close(q, p, atol=1e-3, rtol=1e-3, msg=name)


def test_release_refuses_bad_input_with_one_line(run, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(AnyviewError, match="not a readable checkpoint"):
        make_release(bad, tmp_path / "out")
    with pytest.raises(AnyviewError, match="unknown dtype 'int8'"):
        make_release(run, tmp_path / "out2", dtype="int8")
    assert not (tmp_path / "out").exists() and not (tmp_path / "out2").exists()
    r = anyview("release", "--checkpoint", tmp_path / "none", "--out", tmp_path / "o")
    assert r.returncode != 0 and r.stderr.count("\n") == 1 and "no checkpoint at" in r.stderr


@pytest.mark.parametrize("folder", sorted(p.name for p in (Path(__file__).parents[1] / "releases").iterdir() if p.is_dir()))
def test_shipped_releases_load_as_their_release_json_says(folder):
    """Each folder under releases/ loads as a checkpoint, is the size and policy its release.json
    names, and holds the task its README's command evaluates."""
    root = Path(__file__).parents[1] / "releases" / folder
    meta = json.loads((root / "release.json").read_text())
    assert (root / "policy.pt").stat().st_size == meta["size_bytes"]
    rel = load_checkpoint(root)
    assert rel["policy_config"]["policy"] == meta["policy"] and rel["step"] == meta["step"] and rel["data"]["task"] == meta["task"]
    assert all(v.dtype == torch.float16 for v in rel["model"].values() if v.is_floating_point())
    assert f"--checkpoint releases/{folder} --task {meta['task']}" in (root / "README.md").read_text()
    load_policy(root)  # builds the network and takes the weights, strictly
