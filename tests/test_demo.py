"""`anyview demo`'s code path at a tiny size: both stores, both trainings, the three evaluations on
shared seeds, the story picture and a report that lists both policies' rows; a rerun reuses it all."""

import json

import pytest

from anyview.demo import DemoConfig, plan_seconds, run_demo

pytestmark = pytest.mark.usefixtures("one_thread")

TINY = ["batch_size=8", "log_every=1", "warmup_steps=1", "val_fraction=0", "policy.encoder_dim=16",
        "policy.state_embed_dim=16", "policy.down_dims=[16,32,64]", "policy.diffusion_step_embed_dim=16",
        "policy.n_groups=4", "policy.num_inference_steps=2"]  # fmt: skip


@pytest.mark.slow  # the whole demo at a tiny size: two stores, two trainings, three evaluations (~25 s): make test-slow, and CI, run it
def test_tiny_demo_reports_the_problem_and_the_answer(tmp_path, capsys):
    cfg = DemoConfig(free_episodes=3, fixed_episodes=3, pm_steps=2, dp_steps=2, eval_episodes=1, videos=1, workers=1,
                     train_overrides=TINY)  # fmt: skip
    report = run_demo(tmp_path, cfg, progress=False)
    printed = capsys.readouterr().out
    assert "[1/7] generate free-view episodes" in printed and "[7/7] evaluate DP from new views" in printed
    assert "left)" in printed  # every stage line carries the time still to go
    text = report.read_text()
    rows = [line for line in text.splitlines() if line.startswith(("| pm_dp", "| DP"))]
    assert len(rows) == 3 and rows[0].startswith("| pm_dp") and all("(" in r and "/1)" in r for r in rows)
    infos = {
        k: json.loads((tmp_path / f"eval_{k}/eval_info.json").read_text())
        for k in ("pm_dp_free_view", "dp_fixed", "dp_free_view")
    }
    assert infos["pm_dp_free_view"]["policy"] == "pm_dp" and infos["dp_free_view"]["policy"] == "dp"
    # The answer and the problem are judged on the same unseen cameras and placements.
    assert infos["pm_dp_free_view"]["seeds"] == infos["dp_free_view"]["seeds"] == infos["dp_fixed"]["seeds"]
    assert infos["pm_dp_free_view"]["view_space"] == infos["dp_free_view"]["view_space"] == "default"
    assert infos["dp_fixed"]["view_space"] == "fixed"
    assert (tmp_path / "story.png").stat().st_size > 5000 and "story.png" in text
    # A rerun trains nothing and evaluates nothing again: every stage is found finished.
    before = {k: (tmp_path / f"eval_{k}/eval_info.json").stat().st_mtime_ns for k in infos}
    run_demo(tmp_path, cfg, progress=False)
    assert before == {k: (tmp_path / f"eval_{k}/eval_info.json").stat().st_mtime_ns for k in infos}


def test_plan_covers_every_stage_and_scales_with_the_config():
    small, big = plan_seconds(DemoConfig(pm_steps=100)), plan_seconds(DemoConfig(pm_steps=1000))
    assert list(small) == list(big) and len(small) == 7
    assert big["train pm_dp (free views)"] > small["train pm_dp (free views)"]
    assert sum(plan_seconds(DemoConfig()).values()) < 20 * 60  # the default demo is planned under 20 minutes


def test_story_shows_an_episode_the_answer_solved():
    from anyview.demo import story_episode

    def info(successes):
        return {"videos": ["v"] * 3, "per_episode": [{"success": s} for s in successes]}

    assert story_episode({"pm_dp_free_view": info([False, True, True]), "dp_free_view": info([False, True, False])}) == 2
    assert story_episode({"pm_dp_free_view": info([False, True, True]), "dp_free_view": info([True, True, True])}) == 1
    assert story_episode({"pm_dp_free_view": info([False, False, False]), "dp_free_view": info([False] * 3)}) == 0
