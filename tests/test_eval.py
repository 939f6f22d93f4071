"""Closed-loop evaluation: the loop itself (the expert succeeds through it, random does not),
worker-count invariance, the seed/task refusals, the protocols and the pictures."""

import json

import numpy as np
import pytest
import torch
from cli_inprocess import anyview
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.errors import AnyviewError
from anyview.evaluation import EvalConfig, evaluate
from anyview.evaluation.agents import ChunkAgent
from anyview.evaluation.rollout import episode_specs, wilson_interval
from anyview.evaluation.video import draw_plan
from anyview.sim.placement import CentredRng
from anyview.train import TrainConfig, train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny DP trained for a few steps on lift_cube (its actions are poor, but random enough
    that worker invariance is a real test of the sampling-noise bookkeeping)."""
    root = tmp_path_factory.mktemp("ev")
    store = root / "s.zarr"
    cached_generate("lift_cube", 2, store, image_size=32, workers=1, progress=False)
    cfg = TrainConfig.from_dict({
        "batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 2, "max_steps": 3, "val_fraction": 0.0,
        "policy": {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 3},
    })  # fmt: skip
    old = torch.get_num_threads()
    train("cal_dp", store, root / "run", cfg, progress=False)
    torch.set_num_threads(old)
    return root / "run"


def strip_timings(info: dict) -> dict:
    info = json.loads(json.dumps(info))
    for k in ("eval_s", "episodes_per_min"):
        info["aggregated"].pop(k)
    info.pop("run")
    return info


@pytest.mark.slow  # 20 closed-loop expert episodes (~19 s): make test-slow, and CI, run it
def test_expert_through_the_loop_succeeds(tmp_path):
    # one worker (in this process): test_one_and_two_workers_identical runs the parallel path
    info = evaluate(EvalConfig("expert", "pick_cube", episodes=20, workers=1), tmp_path, progress=False)
    a = info["aggregated"]
    assert a["n_episodes"] == 20
    assert a["pc_success"] >= 95.0, info["per_episode"]
    assert info["seeds"] == list(range(100_000, 100_020))
    assert a["ci95_low"] < a["pc_success"] <= a["ci95_high"] + 1e-9
    saved = json.loads((tmp_path / "eval_info.json").read_text())
    assert saved["per_episode"] == info["per_episode"]
    assert set(saved["per_episode"][0]) >= {"episode", "seed", "success", "steps"}


@pytest.mark.slow  # four closed-loop episodes of 70 steps, rendered (~11 s): make test-slow, and CI, run it
def test_random_policy_scores_about_zero(tmp_path):
    # one worker: the worker-count invariance is test_one_and_two_workers_identical's
    info = evaluate(EvalConfig("random", "pick_cube", episodes=4, workers=1), tmp_path, progress=False)
    assert info["aggregated"]["n_success"] <= 1
    # without success the episode runs to the step limit (or a failure)
    assert all(r["steps"] == 70 or r["failure"] for r in info["per_episode"] if not r["success"])


@pytest.mark.slow  # the same episodes in one and in two worker processes (~25 s): make test-slow, and CI, run it
def test_one_and_two_workers_identical(trained, tmp_path):
    kw = dict(episodes=2, seed=5000, calib_noise=0.05, n_action_steps=6, videos=1)
    one = evaluate(EvalConfig(str(trained), "lift_cube", workers=1, **kw), tmp_path / "w1", progress=False)
    two = evaluate(EvalConfig(str(trained), "lift_cube", workers=2, **kw), tmp_path / "w2", progress=False)
    assert strip_timings(one)["per_episode"] == strip_timings(two)["per_episode"]
    a, b = strip_timings(one), strip_timings(two)
    for d in (a, b):  # paths differ by output folder only
        d["videos"] = [v.split("/")[-1] for v in d["videos"]]
        d["contact_sheet"] = d["contact_sheet"].split("/")[-1]
    assert a == b
    assert (tmp_path / "w1" / "videos" / "episode_000.mp4").stat().st_size > 1000
    assert (tmp_path / "w1" / "contact_sheet.png").exists()
    assert one["policy"] == "cal_dp" and one["calib_noise"] == 0.05


def test_refuses_overlapping_seeds_and_wrong_task(trained, tmp_path):
    with pytest.raises(AnyviewError, match="overlap the training store's scene seeds .*0, 1"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=5, seed=0), tmp_path / "a", progress=False)
    with pytest.raises(AnyviewError, match="trained on task 'lift_cube', not 'pick_cube'"):
        evaluate(EvalConfig(str(trained), "pick_cube", episodes=2), tmp_path / "b", progress=False)
    with pytest.raises(AnyviewError, match="exceeds the policy's horizon"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=2, n_action_steps=9), tmp_path / "c", progress=False)
    with pytest.raises(AnyviewError, match="calib-noise"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=2, calib_noise=-1), tmp_path / "d", progress=False)
    with pytest.raises(AnyviewError, match="valid view spaces"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=2, view_space="nope"), tmp_path / "e", progress=False)
    with pytest.raises(AnyviewError, match="does not fit a cal_dp policy"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=2, sampler="euler"), tmp_path / "f", progress=False)
    with pytest.raises(AnyviewError, match="inference-steps must be >= 1"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=2, inference_steps=0), tmp_path / "g", progress=False)
    assert not (tmp_path / "a").exists()  # refused before anything was written


def test_in_sample_evaluates_the_training_scenes_only(trained, tmp_path):
    # The store holds seeds 0 and 1: --in-sample takes exactly those, and says so in eval_info.
    info = evaluate(EvalConfig(str(trained), "lift_cube", episodes=2, seed=0, in_sample=True, workers=1), tmp_path / "in", progress=False)
    assert info["in_sample"] is True and info["seeds"] == [0, 1]
    with pytest.raises(AnyviewError, match="--in-sample evaluates training scenes only.*first 2"):
        evaluate(EvalConfig(str(trained), "lift_cube", episodes=3, seed=0, in_sample=True), tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_a_policy_runs_its_own_executed_actions_per_chunk_unless_told(trained, tmp_path):
    # policy.n_action_steps is the recipe's choice (plan_path's is not 8); eval takes it unless the
    # command line names another, and a checkpoint from before the field keeps 8.
    from anyview.policies.base import PolicyConfig
    from anyview.policies.loading import load_checkpoint

    ck = load_checkpoint(trained)
    assert ck["policy_config"].get("n_action_steps") is None
    ck["policy_config"]["n_action_steps"] = 2
    two = tmp_path / "two.pt"
    torch.save(ck, two)
    kw = {"episodes": 1, "seed": 5000, "workers": 1}
    assert evaluate(EvalConfig(str(two), "lift_cube", **kw), tmp_path / "own", progress=False)["n_action_steps"] == 2
    assert evaluate(EvalConfig(str(two), "lift_cube", n_action_steps=4, **kw), tmp_path / "told", progress=False)["n_action_steps"] == 4
    assert evaluate(EvalConfig(str(trained), "lift_cube", **kw), tmp_path / "old", progress=False)["n_action_steps"] == 8
    for bad in (0, 9):
        with pytest.raises(AnyviewError, match=f"policy.n_action_steps must be in 1..horizon=8, got {bad}"):
            PolicyConfig.from_dict({"n_action_steps": bad})
    assert PolicyConfig.from_dict({"horizon": 4}).n_action_steps is None  # unset: 8, or a shorter horizon


def test_sampler_override_changes_sampling_not_weights(trained):
    from anyview.train import load_policy

    ddim, ddpm = load_policy(trained), load_policy(trained, sampler="ddpm")
    assert ddim.objective.sampler == "ddim" and ddpm.objective.sampler == "ddpm"
    assert load_policy(trained, inference_steps=7).objective.num_sample_steps == 7
    sd, sp = ddim.state_dict(), ddpm.state_dict()
    assert all(torch.equal(sd[k], sp[k]) for k in sd)


def test_cli_errors_are_one_line(tmp_path):
    r = anyview("eval", "--checkpoint", tmp_path / "missing.pt", "--task", "pick_cube", "--out", tmp_path / "o")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "no checkpoint" in r.stderr
    r = anyview("eval", "--checkpoint", "expert", "--task", "nope", "--out", tmp_path / "o")
    assert r.returncode == 2 and "valid tasks" in r.stderr


def test_multi_view_protocol_reuses_viewpoints(tmp_path):
    specs = episode_specs("multi-view", 7, 300, n_views=3, stable_spread=0.3)
    assert [s.view for s in specs] == [0, 1, 2, 0, 1, 2, 0]
    info = evaluate(EvalConfig("expert", "pick_cube", episodes=4, seed=300, protocol="multi-view", n_views=2, workers=1, videos=4),
                    tmp_path, progress=False)  # fmt: skip
    assert info["aggregated"]["n_success"] == 4
    assert [r["view"] for r in info["per_episode"]] == [0, 1, 0, 1]


def test_centred_rng_shrinks_ranges_only():
    g, c = np.random.default_rng(0), CentredRng(np.random.default_rng(0), 0.25)
    a, b = g.uniform(-1.0, 3.0, 1000), c.uniform(-1.0, 3.0, 1000)
    np.testing.assert_allclose(b, 1.0 + 0.25 * (a - 1.0))
    assert 0.5 - 1e-9 <= b.min() and b.max() <= 1.5 + 1e-9
    assert isinstance(c.uniform(0, 1), float) and isinstance(g.uniform(0, 1), float)
    assert g.integers(10) == c.integers(10)  # discrete draws untouched


def test_calibration_noise_is_per_episode_and_seeded():
    agent = ChunkAgent(policy=None, n_obs=2, n_action_steps=1, calib_noise=0.1)
    obs = {"calib": np.zeros(7)}
    agent.reset(7)
    first = agent.told_calib(obs)
    agent.reset(8)
    other = agent.told_calib(obs)
    agent.reset(7)
    np.testing.assert_array_equal(agent.told_calib(obs), first)
    assert not np.allclose(first, other)
    assert 0.02 < np.std(np.concatenate([first, other])) < 0.3


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert abs(lo - 0.4902) < 1e-3 and abs(hi - 0.9433) < 1e-3
    assert wilson_interval(0, 50)[0] == 0.0 and abs(wilson_interval(0, 50)[1] - 0.0713) < 1e-3
    assert wilson_interval(50, 50)[1] == 1.0
    for n in (1, 7, 50, 333):  # the interval brackets the rate exactly (plots take p - lo >= 0)
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_plan_is_drawn_where_it_projects():
    intr = np.array([50.0, 50.0, 31.5, 31.5])
    ext = geo.make_pose(np.eye(3), [0.0, 0.0, 1.0])  # camera 1 m in front of the base origin
    plan = np.zeros((2, 9))
    plan[:, :3] = [[0.1, 0.0, 0.0], [0.1, 0.0, 0.0]]
    rgb = np.zeros((64, 64, 3), np.uint8)
    img = draw_plan(rgb, plan, ext, intr, scale=4)
    u, v = 50 * 0.1 + 31.5, 31.5  # projected pixel (64-px image)
    ys, xs = np.nonzero(img.sum(-1))
    assert abs(xs.mean() - (u * 4 + 1.5)) < 1.5 and abs(ys.mean() - (v * 4 + 1.5)) < 1.5


def test_subgoals_reached_at_any_step_are_recorded_and_rated():
    """run_episode keeps each subgoal a task reports as reached once it held at any step (a grasp
    may be let go again); subgoal_rates gives the percentage of episodes per subgoal."""
    from anyview.evaluation.rollout import EpisodeSpec, run_episode, subgoal_rates

    class Env:  # 3 steps: "lifted" holds at step 2 only, "placed" never
        height = 8

        class task:
            class workspace:
                lo, hi = (0.3, -0.3, 0.0), (0.7, 0.3, 0.3)

        def reset(self, seed, camera=None, object_spread=1.0):
            self.t = 0
            return self.obs(), {}

        def obs(self):
            return {"state": np.zeros(9, np.float32), "calib": np.array([0, 0, 1.5, 0, 1, 0, 0], np.float32),
                    "intrinsics": np.array([8, 8, 3.5, 3.5], np.float32)}  # fmt: skip

        def step(self, action):
            self.t += 1
            info = {"success": False, "failure": False, "subgoals": {"lifted": self.t == 2, "placed": False}}
            return self.obs(), 0.0, False, self.t == 3, info

    class Agent:
        plan = None

        def reset(self, seed, env):
            pass

        def act(self, obs):
            return np.zeros(9)

    rows = [run_episode(Env(), Agent(), EpisodeSpec(i, i))["row"] for i in range(2)]
    assert [r["subgoals"] for r in rows] == [{"lifted": True, "placed": False}] * 2
    rows[1]["subgoals"]["lifted"] = False
    assert subgoal_rates(rows) == {"lifted": 50.0, "placed": 0.0}
    assert subgoal_rates([{"success": True}]) == {}  # a task without subgoals
