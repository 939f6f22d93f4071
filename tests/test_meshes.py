"""Decimated visual meshes: much lighter, the same picture, and the physics does not change."""

import xml.etree.ElementTree as ET

import numpy as np

from anyview.sim.meshes import decimate_visual_meshes, load_mesh


def test_decimation_replaces_only_heavy_visual_meshes(tmp_path, monkeypatch):
    from anyview.sim.scene import TaskEnv
    from anyview.sim.tasks import make_task

    monkeypatch.setenv("ANYVIEW_CACHE", str(tmp_path))
    xml = TaskEnv(make_task("lift_cube"), mesh_max_faces=None).model.get_xml()
    light = decimate_visual_meshes(xml, max_faces=2000)
    src = {m.get("name"): m.get("file") for m in ET.fromstring(xml).iter("mesh")}
    dst = {m.get("name"): m.get("file") for m in ET.fromstring(light).iter("mesh")}
    changed = [n for n in src if src[n] != dst[n]]
    assert len(changed) >= 5
    before = after = 0
    for name in changed:
        assert "_vis" in name or "pedestal" in name, f"a collision mesh was replaced: {name}"
        v0, f0 = load_mesh(src[name])
        v1, f1 = load_mesh(dst[name])
        assert len(f0) > 2000 and (len(f1) <= 2000 or len(f1) < 0.5 * len(f0))
        before, after = before + len(f0), after + len(f1)
        tol = max(3e-3, 0.015 * np.ptp(v0, axis=0).max())  # ~a pixel at 1 m and 96 px, or 1.5% of its size
        np.testing.assert_allclose(v1.min(0), v0.min(0), atol=tol)
        np.testing.assert_allclose(v1.max(0), v0.max(0), atol=tol)
    assert after < 0.3 * before  # (the pedestal stops at ~6k faces: its sharp edges resist)
    assert list(tmp_path.rglob("*.obj")), "decimated meshes are cached"


def test_same_physics_and_nearly_the_same_picture():
    from anyview.sim.env import FreeViewEnv

    runs = []
    for faces in (None, 2000):
        env = FreeViewEnv("lift_cube", image_size=96, mesh_max_faces=faces)
        states, frames, masks = [], [], []
        robot = {g for g in range(env.scene.model.ngeom) if env.scene.model.geom_bodyid[g] != 0}
        for seed in (4, 5, 6):
            obs, _ = env.reset(seed=seed)
            frames.append(obs["rgb"].astype(np.int16))
            masks.append(np.isin(env.segmentation(), list(robot)))
            for _ in range(12):
                obs, *_ = env.step(env.expert.act(obs))
                states.append(obs["state"])
        runs.append((np.array(states), np.array(frames), np.array(masks)))
        env.close()
    (s0, f0, m0), (s1, f1, m1) = runs
    np.testing.assert_array_equal(s0, s1)  # collision meshes untouched: bit-identical physics
    iou = (m0 & m1).sum() / (m0 | m1).sum()
    print(f"robot-mask IoU {iou:.4f}, mean |rgb diff| {np.abs(f0 - f1).mean():.2f}")
    assert iou > 0.97, f"silhouettes of the scene's bodies differ: IoU {iou:.3f}"
    assert np.abs(f0 - f1).mean() < 3.0  # mean absolute difference in 0-255 intensity
