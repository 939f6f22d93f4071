"""The LeRobot env plug-in (issue 37; integrations/lerobot_env_anyview), with LeRobot itself.

A tiny store (`anyview generate`), exported (`anyview export --format lerobot`), trains LeRobot's
ACT for a few steps (`lerobot-train`), and `lerobot-eval --env.type=anyview` runs it on anyview's
free views and writes LeRobot's eval_info.json. The env gives a policy the keys, shapes, state,
task string and frame the export gave it in training; a bad --env value is one line naming it.

Everything runs in the LeRobot venv that `make lerobot-env` builds (.venv-lerobot, with anyview
and the plug-in installed; ANYVIEW_LEROBOT_PYTHON points at another); without it, or without
the plug-in in it, the module skips. The tests that run lerobot-train / lerobot-eval are also
`slow` (each LeRobot start takes 20+ s on 2 busy cores; the train-and-eval test about a minute):
`pytest -m lerobot tests/test_lerobot_env.py` runs them all, `make test` only the env check.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anyview.data.lerobot_export import task_description
from anyview.data.store import open_store

REPO = Path(__file__).resolve().parents[1]
REPO_ID = "anyview/tiny"
TASK = "pick_cube"
SIZE = 64


def lerobot_python() -> Path | None:
    py = Path(os.environ.get("ANYVIEW_LEROBOT_PYTHON", REPO / ".venv-lerobot/bin/python"))
    return py if py.exists() else None


def plugin_missing() -> str | None:
    """Why the module cannot run here (None: it can); checked once, at collection."""
    py = lerobot_python()
    if py is None:
        return "no LeRobot venv: `make lerobot-env` builds .venv-lerobot (or set ANYVIEW_LEROBOT_PYTHON)"
    probe = (
        "import importlib.util as u, sys; sys.exit(not (u.find_spec('lerobot') and u.find_spec('lerobot_env_anyview')))"
    )
    if subprocess.run([str(py), "-c", probe], capture_output=True, timeout=120, check=False).returncode:
        return f"{py} lacks lerobot or lerobot_env_anyview: rerun `make lerobot-env`"
    return None


SKIP = plugin_missing()
pytestmark = [pytest.mark.lerobot, pytest.mark.skipif(SKIP is not None, reason=SKIP or "")]


def lerobot_env(home: Path) -> dict:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1",
            "OMP_WAIT_POLICY": "PASSIVE", "HF_LEROBOT_HOME": str(home), "WANDB_MODE": "disabled",
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}  # fmt: skip


def lerobot_script(name: str, *args, home: Path, cwd: Path) -> subprocess.CompletedProcess:
    """LeRobot's console script `name` (lerobot-train, lerobot-eval) of the LeRobot venv."""
    py = lerobot_python()
    script = py.with_name(name)
    cmd = [str(script)] if script.exists() else [str(py), "-m", f"lerobot.scripts.{name.replace('-', '_')}"]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, timeout=1800, cwd=cwd,
                          env=lerobot_env(home), check=False)  # fmt: skip


def anyview_cli(*args) -> None:
    r = subprocess.run([sys.executable, "-m", "anyview", *map(str, args)], capture_output=True, text=True,
                       timeout=1800, check=False)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]


def tail(r: subprocess.CompletedProcess, n: int = 4000) -> str:
    return (r.stdout + r.stderr)[-n:]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("lerobot_env")


@pytest.fixture(scope="module")
def store(work) -> Path:
    out = work / "tiny.zarr"
    anyview_cli("generate", "--task", TASK, "--episodes", 3, "--image-size", SIZE, "--out", out, "--workers", 1)
    return out


@pytest.fixture(scope="module")
def exported(store, work) -> Path:
    out = work / "tiny_lerobot"
    anyview_cli("export", store, "--format", "lerobot", "--out", out, "--repo-id", REPO_ID)
    return out


EVAL_ENV = ["--env.discover_packages_path=lerobot_env_anyview", "--env.type=anyview", f"--env.task={TASK}",
            f"--env.image_size={SIZE}"]  # fmt: skip


@pytest.mark.slow
def test_lerobot_eval_runs_a_policy_trained_on_an_export(exported, work):
    # ACT rather than diffusion: one forward pass per action chunk at eval, where diffusion runs
    # its denoising loop (100 UNet passes) for every 8 actions. Small, its backbone randomly
    # initialised (ImageNet weights need the network), 4 steps: this checks the plumbing, not
    # the policy.
    run = work / "train_act"
    r = lerobot_script(
        "lerobot-train", f"--dataset.repo_id={REPO_ID}", f"--dataset.root={exported}", "--dataset.video_backend=pyav",
        "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null", "--policy.chunk_size=10", "--policy.n_action_steps=10",
        "--policy.dim_model=64", "--policy.dim_feedforward=128", "--policy.n_heads=2", "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1", "--policy.latent_dim=8", "--batch_size=2", "--steps=4", "--save_freq=4",
        "--log_freq=1", "--eval_freq=0", "--num_workers=0", "--wandb.enable=false", f"--output_dir={run}",
        home=work / "hf_home", cwd=work,
    )  # fmt: skip
    assert r.returncode == 0, tail(r)
    policy = run / "checkpoints/last/pretrained_model"
    cfg = json.loads((policy / "config.json").read_text())
    assert cfg["input_features"]["observation.images.free_view"]["shape"] == [3, SIZE, SIZE]

    out = work / "eval"
    r = lerobot_script(
        "lerobot-eval", f"--policy.path={policy}", *EVAL_ENV, "--eval.n_episodes=2", "--eval.batch_size=1",
        "--policy.device=cpu", "--seed=200000", f"--output_dir={out}", home=work / "hf_home", cwd=work,
    )  # fmt: skip
    assert r.returncode == 0, tail(r)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    (task_info,) = info["per_task"]
    assert task_info["task_group"] == "anyview" and len(task_info["metrics"]["successes"]) == 2
    assert info["per_group"]["anyview"]["n_episodes"] == 2
    assert all(Path(p).is_file() for p in info["overall"]["video_paths"])


def test_the_env_gives_what_the_export_gave_in_training(exported, store, work):
    root = open_store(store)
    frame0 = work / "frame0.npy"
    np.save(frame0, root["data/rgb"][0])
    expect = work / "expect.json"
    expect.write_text(json.dumps({"task": TASK, "image_size": SIZE, "seed0": int(root["meta/seed"][0])}))
    r = subprocess.run([str(lerobot_python()), str(REPO / "tests/lerobot_env_client.py"), "match", exported, REPO_ID,
                        expect, frame0], capture_output=True, text=True, timeout=1800, env=lerobot_env(work / "hf_home"),
                       check=False)  # fmt: skip
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and lines, tail(r)
    got = json.loads(lines[-1].removeprefix("RESULT "))
    assert got["problems"] == []
    assert got["keys"] == ["observation.images.free_view", "observation.state"]
    assert got["psnr_db"] > 30  # the export's AV1 against the env's exact frame
    assert got["task"] == task_description(TASK) and got["max_episode_steps"] == 70


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "named"),
    [(["--env.task=nope"], ["unknown task 'nope'", "pick_cube"]),
     ([f"--env.task={TASK}", "--env.view_space=y9"], ["unknown view space 'y9'", "for task pick_cube", "default"])],
)  # fmt: skip
def test_a_bad_env_value_is_one_line_naming_it(args, named, work, tmp_path):
    r = lerobot_script("lerobot-eval", "--env.discover_packages_path=lerobot_env_anyview", "--env.type=anyview", *args,
                       "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}",
                       home=work / "hf_home", cwd=tmp_path)  # fmt: skip
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("lerobot_env_anyview.configs.AnyviewEnvConfigError: "), tail(r)
    assert all(s in last for s in named), last
    assert not (tmp_path / "eval").exists()
