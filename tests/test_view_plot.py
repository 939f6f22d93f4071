"""Where each evaluation episode's camera stood, and `anyview plot-views` (issue 35)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from anyview import geometry as geo
from anyview.cli import main
from anyview.errors import AnyviewError
from anyview.evaluation.view_plot import binned, plot_views
from anyview.sim.camera import Shell


def test_placement_recovers_the_shell_coordinates_and_fovy():
    shell = Shell(around=(0.5, 0.0, 0.8), azimuth=(-120, 120), elevation=(10, 75), distance=(0.7, 2.5))
    for az, el, d, fovy in [(30.0, 20.0, 1.2, 45.0), (-110.0, 70.0, 2.4, 22.0), (0.0, 10.0, 0.7, 60.0)]:
        eye = shell.point(az, el, d)
        calib = geo.pose_to_calib(geo.pose_inv(geo.look_at(eye, shell.around)))
        k = geo.intrinsics_from_fovy(fovy, 64, 48)
        p = geo.camera_placement(calib, k, 48, shell.around)
        assert p["distance_m"] == pytest.approx(d, abs=1e-9)
        assert p["azimuth_deg"] == pytest.approx(az, abs=1e-6) and p["elevation_deg"] == pytest.approx(el, abs=1e-6)
        assert p["fovy_deg"] == pytest.approx(fovy, abs=1e-6)


def test_binned_counts_every_episode_once_with_its_interval():
    v = np.array([0.0, 0.1, 0.5, 0.9, 1.0, 1.0])
    ok = np.array([1, 0, 1, 1, 0, 1], bool)
    b = binned(v, ok, np.linspace(0, 1, 3))
    assert [c["n"] for c in b] == [2, 4] and [c["k"] for c in b] == [1, 3]  # 1.0 falls in the last, closed bin
    assert all(c["ci95"][0] <= c["pc"] <= c["ci95"][1] for c in b)


def fake_eval(path, n, rate, rng):
    rows = [{"episode": i, "seed": i, "success": bool(rng.random() < rate),
             "camera": {"distance_m": float(rng.uniform(0.7, 2.5)), "azimuth_deg": float(rng.uniform(-120, 120)),
                        "elevation_deg": float(rng.uniform(10, 75)), "fovy_deg": float(rng.uniform(20, 60))}}
            for i in range(n)]  # fmt: skip
    path.mkdir(parents=True)
    (path / "eval_info.json").write_text(json.dumps({"policy": "pm_dp", "view_space": "wide", "per_episode": rows}))
    return rows


def test_plot_views_writes_the_picture_and_its_numbers(tmp_path):
    rng = np.random.default_rng(0)
    fake_eval(tmp_path / "a", 40, 0.9, rng)
    fake_eval(tmp_path / "b", 30, 0.2, rng)
    out = tmp_path / "plots" / "views.png"
    assert main(["plot-views", f"{tmp_path / 'a'}=good", str(tmp_path / "b" / "eval_info.json") + "=bad", "--out", str(out), "--bins", "4"]) == 0
    assert out.stat().st_size > 10_000
    numbers = json.loads(out.with_suffix(".json").read_text())["bins"]
    for axis in ("distance_m", "azimuth_deg", "elevation_deg", "fovy_deg"):
        assert sum(c["n"] for c in numbers[axis]["evals"]["good"]) == 40 and sum(c["n"] for c in numbers[axis]["evals"]["bad"]) == 30
        assert len(numbers[axis]["edges"]) == 5


def test_an_evaluation_without_camera_records_is_named(tmp_path, capsys):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "eval_info.json").write_text(json.dumps({"per_episode": [{"success": True}]}))
    with pytest.raises(AnyviewError, match="do not record the camera"):
        plot_views([str(tmp_path / "old")], tmp_path / "x.png")
    assert main(["plot-views", str(tmp_path / "missing"), "--out", str(tmp_path / "y.png")]) != 0
    assert "not a readable eval_info.json" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "y.png").exists()
