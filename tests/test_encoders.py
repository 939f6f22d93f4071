"""Observation encoders and EMA: shapes, input handling, crop geometry, parameter count, schedule."""

import itertools

import pytest
import torch
from torch import nn

from anyview.nn.ema import EMA
from anyview.nn.encoders import CropAugment, ObsEncoder, RgbdEncoder, StateMLP, resnet18_gn, small_cnn


def images(n: int, size: int = 64, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (n, 3, size, size), dtype=torch.uint8, generator=g)
    depth = torch.rand(n, 1, size, size, generator=g) * 2.5 + 0.3
    return rgb, depth


def n_params(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


@pytest.mark.parametrize("make,out_dim", [(small_cnn, 128), (resnet18_gn, 512)])
def test_rgbd_encoder_shape_and_uint8(make, out_dim):
    enc = RgbdEncoder(make())
    rgb, depth = images(3)
    feat = enc(rgb, depth)
    assert feat.shape == (3, out_dim) and enc.out_dim == out_dim
    assert feat.dtype == torch.float32 and torch.isfinite(feat).all()
    x = enc.preprocess(rgb, depth)
    assert x.shape == (3, 4, 64, 64)
    # uint8 255 and float 1.0 are the same colour
    white = torch.full((1, 3, 8, 8), 255, dtype=torch.uint8)
    assert torch.allclose(
        enc.preprocess(white, depth[:1, :, :8, :8]), enc.preprocess(white.float() / 255, depth[:1, :, :8, :8])
    )


def test_depth_channel_scaled_and_used():
    torch.manual_seed(0)
    enc = RgbdEncoder(small_cnn()).eval()
    rgb, depth = images(2)
    d = depth.clone()
    d[:, :, :4] = 0.0  # invalid
    d[:, :, 4:8] = 10.0  # beyond the clip
    d[:, :, 8:12] = float("nan")
    ch = enc.preprocess(rgb, d)[:, 3:]
    assert (ch[:, :, :4] == 0).all() and (ch[:, :, 8:12] == 0).all()
    assert torch.allclose(ch[:, :, 4:8], torch.ones(1))
    assert 0.0 < ch[:, :, 12:].min() and ch.max() <= 1.0
    with torch.no_grad():
        a, b = enc(rgb, depth), enc(rgb, depth.flip(-1))
    assert (a - b).abs().max() > 1e-4


def test_resnet18_gn_parameter_count():
    # torchvision resnet18 without its fc: 11.18M; + 4th input channel (64*49) + 512x512 projection
    count = n_params(resnet18_gn(in_channels=4, out_dim=512))
    assert 11.3e6 < count < 11.6e6
    assert not any(isinstance(m, nn.BatchNorm2d) for m in resnet18_gn().modules())


def test_small_cnn_backward():
    enc = RgbdEncoder(small_cnn())
    rgb, depth = images(4)
    enc(rgb, depth).square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in enc.parameters())


def coordinate_images(n: int, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    # rgb holds (row, col) of each pixel, depth holds row*size+col: a crop reveals its offset
    rows = torch.arange(size).view(size, 1).expand(size, size)
    cols = torch.arange(size).view(1, size).expand(size, size)
    rgb = torch.stack([rows, cols, torch.zeros_like(rows)]).to(torch.uint8).expand(n, 3, size, size).clone()
    depth = (rows * size + cols).float().expand(n, 1, size, size).clone()
    return rgb, depth


def test_crop_train_random_and_aligned():
    size, crop = 40, 32
    aug = CropAugment(crop).train()
    rgb, depth = coordinate_images(64, size)
    torch.manual_seed(1)
    r1, d1 = aug(rgb, depth)
    r2, _ = aug(rgb, depth)
    assert r1.shape == (64, 3, crop, crop) and d1.shape == (64, 1, crop, crop) and r1.dtype == torch.uint8
    top, left = r1[:, 0, 0, 0].long(), r1[:, 1, 0, 0].long()
    assert not torch.equal(r1, r2)
    assert len(set(zip(top.tolist(), left.tolist()))) > 10  # each image its own window
    assert 0 <= top.min() and top.max() <= size - crop and 0 <= left.min() and left.max() <= size - crop
    # depth window at the same place as rgb, and each window is a contiguous block
    assert torch.equal(d1[:, 0, 0, 0].long(), top * size + left)
    expected = (
        (top.view(-1, 1, 1) + torch.arange(crop).view(1, -1, 1)) * size + left.view(-1, 1, 1) + torch.arange(crop)
    )
    assert torch.equal(d1[:, 0].long(), expected)
    # deterministic given torch's RNG
    torch.manual_seed(1)
    r3, _ = aug(rgb, depth)
    assert torch.equal(r1, r3)


def test_crop_eval_is_centre():
    size, crop = 40, 32
    aug = CropAugment(crop).eval()
    rgb, depth = coordinate_images(3, size)
    r1, d1 = aug(rgb, depth)
    r2, d2 = aug(rgb, depth)
    assert torch.equal(r1, r2) and torch.equal(d1, d2)
    c = (size - crop) // 2
    assert (r1[:, 0, 0, 0] == c).all() and (r1[:, 1, 0, 0] == c).all() and (d1[:, 0, 0, 0] == c * size + c).all()


def test_encoder_with_crop():
    enc = RgbdEncoder(small_cnn(), crop=CropAugment(56))
    rgb, depth = images(2)
    assert enc.preprocess(rgb, depth).shape == (2, 4, 56, 56)
    assert enc(rgb, depth).shape == (2, 128)


def test_obs_encoder_shape():
    n_obs, b = 3, 2
    obs = ObsEncoder(RgbdEncoder(small_cnn()), StateMLP(9, 64, 64), n_obs)
    rgb, depth = images(b * n_obs)
    batch = {
        "rgb": rgb.view(b, n_obs, 3, 64, 64),
        "depth": depth.view(b, n_obs, 1, 64, 64),
        "state": torch.randn(b, n_obs, 9),
    }
    cond = obs(batch)
    assert obs.out_dim == n_obs * (128 + 64) and cond.shape == (b, obs.out_dim)
    # the frames stay in order: the features of sample 1 frame 2 are those of that image alone
    with torch.no_grad():
        alone = obs.rgbd_encoder(rgb[5:6], depth[5:6])
    assert torch.allclose(cond[1, 2 * 192 : 2 * 192 + 128], alone[0], atol=1e-5)
    with pytest.raises(ValueError):
        obs({k: v[:, :2] for k, v in batch.items()})


def test_ema_schedule_and_average():
    torch.manual_seed(0)
    model = nn.Linear(4, 4)
    ema = EMA(model, power=0.75)
    assert not ema.averaged_model.training
    assert not any(p.requires_grad for p in ema.averaged_model.parameters())
    decays = [ema.get_decay(s) for s in range(2000)]
    assert decays[0] == decays[1] == 0.0
    assert decays[2] == pytest.approx(1 - 2**-0.75)
    assert all(a <= b for a, b in itertools.pairwise(decays)) and decays[-1] < 0.9999
    assert EMA(model).get_decay(10**8) == 0.9999
    # average a sequence of targets and compare with the schedule applied by hand
    expected = model.weight.detach().clone()
    for step in range(20):
        with torch.no_grad():
            model.weight.add_(1.0)
        d = ema.get_decay(step)
        expected = d * expected + (1 - d) * model.weight.detach()
        ema.update(model)
        assert ema.decay == d
    w = ema.averaged_model.weight
    assert torch.allclose(w, expected, atol=1e-5)
    assert (w < model.weight).all()  # lags behind the model ...
    assert ((model.weight - w) < 20).all()  # ... but moved toward it


def test_ema_frozen_buffers_round_trip():
    model = nn.Sequential(nn.Linear(3, 3), nn.BatchNorm1d(3))
    model[0].requires_grad_(False)
    ema = EMA(model)
    for _ in range(5):
        with torch.no_grad():
            for p in model.parameters():
                p.add_(1.0)
        model[1].running_mean.add_(2.0)
        ema.update(model)
    assert torch.equal(ema.averaged_model[0].weight, model[0].weight)  # frozen: copied
    assert torch.equal(ema.averaged_model[1].running_mean, model[1].running_mean)  # buffers as they are
    assert not torch.equal(ema.averaged_model[1].weight, model[1].weight)  # trained: averaged
    state = ema.state_dict()
    other = EMA(nn.Sequential(nn.Linear(3, 3), nn.BatchNorm1d(3)))
    other.load_state_dict(state)
    assert other.optimization_step == 5 and other.decay == ema.decay
    for a, b in zip(other.averaged_model.state_dict().values(), ema.averaged_model.state_dict().values()):
        assert torch.equal(a, b)
    target = nn.Sequential(nn.Linear(3, 3), nn.BatchNorm1d(3))
    other.copy_to(target)
    assert torch.equal(target[1].weight, ema.averaged_model[1].weight)
    assert torch.equal(target[1].running_mean, ema.averaged_model[1].running_mean)


def test_obs_encoder_images_of_the_latest_frames_only():
    n_obs, b, k = 4, 2, 2
    obs = ObsEncoder(RgbdEncoder(small_cnn()), StateMLP(9, 64, 64), n_obs, n_images=k)
    rgb, depth = images(b * n_obs)
    batch = {
        "rgb": rgb.view(b, n_obs, 3, 64, 64),
        "depth": depth.view(b, n_obs, 1, 64, 64),
        "state": torch.randn(b, n_obs, 9),
    }
    cond = obs(batch)
    assert obs.out_dim == k * 128 + n_obs * 64 and cond.shape == (b, obs.out_dim)
    with torch.no_grad():
        last = obs.rgbd_encoder(rgb[7:8], depth[7:8])  # sample 1, frame 3 (the latest)
        states = obs.state_mlp(batch["state"]).flatten(1)
    assert torch.allclose(cond[1, 128:256], last[0], atol=1e-5)
    assert torch.allclose(cond[:, k * 128 :], states, atol=1e-5)  # every state still counts
    # older frames' images do not matter
    older = dict(batch, rgb=batch["rgb"].clone())
    older["rgb"][:, : n_obs - k] = 0
    with torch.no_grad():
        assert torch.equal(obs(older), obs(batch))
    with pytest.raises(ValueError):
        ObsEncoder(RgbdEncoder(small_cnn()), StateMLP(9, 64, 64), n_obs, n_images=5)
