"""The training reader: windows padded at episode edges, normalisation, splits by episode."""

import numpy as np
import pytest
import torch
from store_cache import generate as cached_generate

from anyview.data.dataset import FreeViewDataset, Normalizer, split_episodes
from anyview.errors import BadConfigError


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("rd") / "r.zarr"
    cached_generate("lift_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


def test_windows_are_padded_inside_their_episode(store):
    ds = FreeViewDataset(store, n_obs=8, horizon=8)
    s0, e0 = ds.ep_start[1], ds.ep_end[1]
    first = ds[s0]
    # before the episode starts: its first frame repeated
    assert all(torch.equal(first["rgb"][i], first["rgb"][-1]) for i in range(8))
    np.testing.assert_array_equal(first["state"].numpy(), np.repeat(ds.state_n[s0][None], 8, 0))
    np.testing.assert_array_equal(first["action"].numpy(), ds.action_n[s0 : s0 + 8])
    last = ds[e0 - 1]
    np.testing.assert_array_equal(last["action"].numpy(), np.repeat(ds.action_n[e0 - 1][None], 8, 0))
    np.testing.assert_array_equal(last["state"].numpy(), ds.state_n[e0 - 8 : e0])
    assert torch.equal(last["calib"], torch.from_numpy(ds.calib[1]))
    # no window reaches into a neighbouring episode
    for t in range(len(ds)):
        obs, act, e = ds.indices(t)
        assert ds.ep_start[e] <= obs.min() and act.max() < ds.ep_end[e]


def test_shapes_and_dtypes_through_a_dataloader(store):
    ds = FreeViewDataset(store)
    b = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True)))
    assert b["rgb"].shape == (4, 8, 3, 32, 32) and b["rgb"].dtype == torch.uint8
    assert b["depth"].shape == (4, 8, 1, 32, 32) and b["depth"].dtype == torch.float32
    assert b["state"].shape == (4, 8, 9) and b["action"].shape == (4, 8, 9)
    assert b["calib"].shape == (4, 7) and b["intrinsics"].shape == (4, 4)
    assert 0.1 < b["depth"][b["depth"] > 0].median() < 5.0  # metres


def test_normalizer_maps_to_unit_range_and_back(store, tmp_path):
    ds = FreeViewDataset(store)
    for key, raw, n in (("state", ds.state, ds.state_n), ("action", ds.action, ds.action_n)):
        assert n.min() >= -1 - 1e-6 and n.max() <= 1 + 1e-6
        np.testing.assert_allclose(ds.normalizer.unnormalize(key, n), raw, atol=1e-5)
        t = ds.normalizer.unnormalize(key, torch.from_numpy(n))
        np.testing.assert_allclose(t.numpy(), raw, atol=1e-5)
    ds.normalizer.save(tmp_path / "stats.json")
    back = Normalizer.load(tmp_path / "stats.json")
    np.testing.assert_array_equal(back.normalize("action", ds.action), ds.action_n)


def test_a_dimension_that_never_varies_decodes_to_its_constant():
    # push_stick's expert never turns the hand or opens the gripper: those action dimensions are
    # constant. They normalise to 0, and whatever the network predicts there must decode to the
    # constant, exactly (it once decoded 0 as constant + 0.5: a hand turned by ~70 degrees and
    # every push_stick, plan_path and strike_ball policy at 0%).
    rng = np.random.default_rng(0)
    action = rng.normal(size=(50, 9)).astype(np.float32)
    action[:, 3:7] = (0.0, 0.7071068, 0.7071068, 0.0)
    action[:, 7:] = 0.0
    norm = Normalizer.fit({"action": action})
    n = norm.normalize("action", action)
    assert np.all(n[:, 3:] == 0) and np.abs(n[:, :3]).max() <= 1 + 1e-6
    for pred in (n, n + rng.normal(size=n.shape).astype(np.float32) * 0.3):
        back = norm.unnormalize("action", pred)
        np.testing.assert_array_equal(back[:, 3:], action[:, 3:])
        tb = norm.unnormalize("action", torch.from_numpy(pred))
        assert tb.dtype == torch.float32
        np.testing.assert_array_equal(tb[:, 3:].numpy(), action[:, 3:])
    np.testing.assert_allclose(norm.unnormalize("action", n), action, atol=1e-5)


def test_splits_by_episode(store):
    train, val = split_episodes(10, 0.2, seed=3)
    assert len(val) == 2 and not set(train) & set(val) and sorted(train + val) == list(range(10))
    assert split_episodes(10, 0.2, seed=3) == (train, val)
    tr, va = split_episodes(3, 1 / 3)
    ds_tr = FreeViewDataset(store, episodes=tr)
    ds_va = FreeViewDataset(store, episodes=va, normalizer=ds_tr.normalizer)
    assert len(ds_tr) + len(ds_va) == len(FreeViewDataset(store))
    assert ds_va.normalizer is ds_tr.normalizer


def test_wrong_task_and_bad_indices_are_refused(store):
    with pytest.raises(BadConfigError, match="holds task 'lift_cube'"):
        FreeViewDataset(store, task="pick_cube")
    with pytest.raises(BadConfigError, match="out of range"):
        FreeViewDataset(store, episodes=[5])
