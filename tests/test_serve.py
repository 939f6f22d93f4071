"""`anyview serve` and anyview.client against a real server process on loopback: the same
actions as in-process evaluation, one error reply per malformed message with the session still
usable, concurrent clients in their own processes with their own histories, a killed client's
session freed, the token, the default bind."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch
from cli_inprocess import anyview
from serve_helpers import CALIB, INTRINSICS, SIZE, frames, running_server, save_tiny_checkpoint

from anyview import geometry as geo
from anyview.client import PolicyClient, ServerError, ServerUnavailable
from anyview.evaluation.agents import ChunkAgent, ServedAgent
from anyview.serve.protocol import ProtocolError, pack, unpack
from anyview.serve.server import read_token
from anyview.train import load_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # the server runs 1 thread: so does the reference here
LIMIT = 65536  # the test server's --max-message-bytes
HELPERS = Path(__file__).with_name("serve_helpers.py")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("serve")
    ck = save_tiny_checkpoint(root / "ck.pt", data={"task": "lift_cube", "seeds": [0, 1]})
    est = save_tiny_checkpoint(root / "est.pt", "calib_est")
    token = root / "token"
    token.write_text("s3cret-token-for-tests\n")
    with running_server("--checkpoint", str(ck), "--token-file", str(token), "--estimator", str(est),
                        "--max-message-bytes", str(LIMIT), "--quiet") as (url, proc):  # fmt: skip
        yield {"url": url, "token": str(token), "ck": ck, "est": est, "proc": proc}
    assert proc.returncode == 0 or proc.returncode == -15, proc.stderr.read()[-2000:]


def client(served, **kw) -> PolicyClient:
    return PolicyClient(served["url"], token_file=served["token"], **kw)


def reference_actions(ck, seed: int, fs: list[dict], n_action_steps: int = 1, estimator=None) -> list[list[float]]:
    """The in-process evaluator's agent on the same frames and calibration."""
    agent = ChunkAgent(load_policy(ck), 2, n_action_steps, estimator=estimator)
    agent.reset(seed)
    cam = {"intrinsics": INTRINSICS} if estimator else {"intrinsics": INTRINSICS, "calib": CALIB, "extrinsics": geo.calib_to_pose(CALIB)}
    with torch.inference_mode():
        return [agent.act({**f, **cam}).tolist() for f in fs]


# --------------------------------------------------------------------------- the wire format
def test_arrays_round_trip_exactly():
    msg = {"type": "infer", "a": np.array([1.5, np.pi, -0.0], np.float32), "b": np.arange(6, dtype=">u2").reshape(2, 3),
           "c": np.float64(2.5), "n": [1, "x"]}  # fmt: skip
    back = unpack(pack(msg))
    assert back["a"].dtype == np.float32 and back["a"].tobytes() == msg["a"].tobytes()
    assert back["b"].dtype == np.dtype("<u2") and np.array_equal(back["b"], msg["b"])
    assert back["c"] == 2.5 and back["n"] == [1, "x"]
    back["a"][0] = 1.0  # decoded arrays are writable (torch.from_numpy warns otherwise)
    for bad, match in [(b"\xc1", "not a msgpack"), ("text", "text frame"), (msgpack.packb([1]), "msgpack map"),
                       (msgpack.packb({"x": 1}), "'type'"),
                       (msgpack.packb({"type": "infer", "s": {"__ndarray__": True, "dtype": "|O", "shape": [1], "data": b"x"}}), "dtype"),
                       (msgpack.packb({"type": "infer", "s": {"__ndarray__": True, "dtype": "<f4", "shape": [3], "data": b"x"}}), "needs 12 bytes")]:  # fmt: skip
        with pytest.raises(ProtocolError, match=match):
            unpack(bad)


def test_token_file_must_be_a_real_secret(tmp_path):
    (tmp_path / "t").write_text("short\n")
    with pytest.raises(Exception, match="at least 16 characters"):
        read_token(tmp_path / "t")
    with pytest.raises(Exception, match="cannot read"):
        read_token(tmp_path / "missing")
    (tmp_path / "t").write_text("  a-long-enough-token-1234\n")
    assert read_token(tmp_path / "t") == "a-long-enough-token-1234"


# --------------------------------------------------------------------------- the served policy
def test_hello_describes_the_policy_and_binds_loopback(served):
    assert "ws://127.0.0.1:" in served["proc"].banner and "token required" in served["proc"].banner
    with client(served) as c:
        h = c.hello
    assert (h["policy"], h["task"], h["n_obs"], h["horizon"], h["image_size"]) == ("cal_dp", "lift_cube", 2, 8, SIZE)
    assert h["observations"]["rgb"] == {"dtype": "uint8", "shape": [SIZE, SIZE, 3]}
    assert h["calibration"] == {"required": True, "estimated": True} and h["max_message_bytes"] == LIMIT
    from anyview.cli import build_parser

    assert build_parser().parse_args(["serve", "--checkpoint", "x"]).host == "127.0.0.1"


@pytest.mark.slow  # an episode through a served policy and the same one in-process (~10 s): make test-slow, and CI, run it
def test_served_episode_gives_the_in_process_actions(served, tmp_path):
    """One simulated episode through the server, against the same episode in-process: the same
    actions bit for bit (sampling noise, calibration noise, n_action_steps all follow the seed)."""
    from anyview.evaluation import EvalConfig, evaluate
    from anyview.evaluation.rollout import EpisodeSpec, run_episode
    from anyview.sim.env import FreeViewEnv

    class Recorder:
        def __init__(self, agent):
            self.agent, self.actions = agent, []

        def __getattr__(self, name):
            return getattr(self.agent, name)

        def act(self, obs):
            a = self.agent.act(obs)
            self.actions.append(np.asarray(a).copy())
            return a

    spec = EpisodeSpec(0, 5000)
    env = FreeViewEnv("lift_cube", image_size=SIZE)
    try:
        local = Recorder(ChunkAgent(load_policy(served["ck"]), 2, 6, calib_noise=0.05))
        remote = Recorder(ServedAgent(client(served), 6, calib_noise=0.05))
        with torch.inference_mode():
            row_local = run_episode(env, local, spec)["row"]
        row_remote = run_episode(env, remote, spec)["row"]
        remote.agent.close()
    finally:
        env.close()
    assert len(local.actions) == len(remote.actions) == row_local["steps"] > 6
    assert all(a.tobytes() == b.tobytes() for a, b in zip(local.actions, remote.actions))
    assert row_local == row_remote
    # the same through `anyview eval --server`'s runner
    info = evaluate(EvalConfig(None, "lift_cube", episodes=1, seed=5000, calib_noise=0.05, n_action_steps=6, workers=1,
                               server=served["url"], token_file=served["token"]), tmp_path, progress=False)  # fmt: skip
    assert info["per_episode"] == [row_local] and info["server"] == served["url"] and info["policy"] == "cal_dp"


def test_eval_server_refusals(served, tmp_path):
    from anyview.errors import AnyviewError
    from anyview.evaluation import EvalConfig, evaluate

    kw = dict(episodes=1, seed=5000, workers=1, server=served["url"], token_file=served["token"])
    with pytest.raises(AnyviewError, match="--sampler: set by `anyview serve`"):
        evaluate(EvalConfig(None, "lift_cube", sampler="ddpm", **kw), tmp_path / "a", progress=False)
    with pytest.raises(AnyviewError, match="trained on task 'lift_cube', not 'pick_cube'"):
        evaluate(EvalConfig(None, "pick_cube", **kw), tmp_path / "b", progress=False)
    with pytest.raises(AnyviewError, match="overlap the training store's scene seeds"):
        evaluate(EvalConfig(None, "lift_cube", **{**kw, "seed": 0}), tmp_path / "c", progress=False)
    with pytest.raises(ServerUnavailable, match="cannot reach ws://127.0.0.1:9"):
        evaluate(EvalConfig(None, "lift_cube", **{**kw, "server": "ws://127.0.0.1:9"}), tmp_path / "d", progress=False)
    r = anyview("eval", "--task", "lift_cube", "--out", tmp_path / "e")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "--checkpoint" in r.stderr and "--server" in r.stderr
    assert not any((tmp_path / x).exists() for x in "abcde")


def test_estimated_calibration_matches_in_process(served):
    fs = frames(11, 3)
    with client(served) as c:
        assert c.reset(intrinsics=INTRINSICS, calib="estimated", seed=11, n_action_steps=1)["calib"] == "estimated"
        steps = [c.infer(**f) for f in fs]
    assert all(s.calib_estimate.shape == (7,) and np.all(np.isfinite(s.calib_estimate)) for s in steps)
    expected = reference_actions(served["ck"], 11, fs, estimator=load_policy(served["est"]))
    assert [s.action.tolist() for s in steps] == expected


# --------------------------------------------------------------------------- bad input
def _infer(f: dict, **change) -> dict:
    return {"type": "infer", **f, **change}


def _reset(**change) -> dict:
    return {"type": "reset", "intrinsics": INTRINSICS, "calib": CALIB, **change}


def bad_messages(f: dict) -> list[tuple[object, str]]:
    """(message, what the error must name): every way a robot can get a message wrong."""
    arr = lambda dtype, shape, data: {"__ndarray__": True, "dtype": dtype, "shape": shape, "data": data}  # noqa: E731
    nan_state = f["state"].copy()
    nan_state[2] = np.nan
    inf_calib = CALIB.copy()
    inf_calib[0] = np.inf
    return [
        (b"\x00\xc1garbage\xff", "not a msgpack message"),
        ("hello", "text frame"),
        (msgpack.packb([1, 2, 3]), "msgpack map"),
        (pack({"kind": "infer"}), "needs a 'type'"),
        (pack({"type": "dance"}), "unknown message type 'dance'"),
        (pack(_infer(f, state=f["state"][:8])), "state must be float32/float64 [9], got float32 [8]"),
        (pack(_infer(f, state=f["state"].astype(np.int32))), "state must be float32/float64 [9], got int32"),
        (pack(_infer(f, state=nan_state)), "state contains NaN or inf"),
        (pack(_infer(f, state=["a"] * 9)), "state must be"),
        (pack(_reset(calib=None, extrinsics=[[1, 0, 0, 0], [0, 1, 0]])), "not a regular array of numbers"),
        (pack(_infer(f, rgb=f["rgb"].astype(np.float32))), "rgb must be uint8 [32, 32, 3]"),
        (pack(_infer(f, rgb=np.zeros((64, 64, 3), np.uint8))), "got uint8 [64, 64, 3]"),
        (pack(_infer(f, depth=f["depth"].astype(np.float32) / 1000)), "depth must be uint16 [32, 32] in millimetres"),
        (pack({"type": "infer", "state": f["state"], "rgb": f["rgb"]}), "infer lacks depth"),
        (pack(_infer(f, object_state=np.zeros(7))), "unknown field(s) 'object_state'"),
        (pack(_infer(f, colour="red")), "unknown field(s) 'colour'"),
        (pack(_infer(f, state=arr("|O", [9], b"x" * 9))), "array dtype '|O'"),
        (pack(_infer(f, state=arr("<f4", [9], b"x" * 5))), "needs 36 bytes, got 5"),
        (pack(_infer(f, pad=b"x" * (LIMIT + 1))), f"exceeds the server's limit of {LIMIT} bytes"),
        (pack({"type": "reset", "intrinsics": INTRINSICS}), "missing calibration"),
        (pack({"type": "reset", "calib": CALIB}), "reset needs 'intrinsics'"),
        (pack(_reset(calib=inf_calib)), "calib contains NaN or inf"),
        (pack(_reset(calib=CALIB * np.array([1, 1, 1, 2, 2, 2, 2], np.float32))), "quaternion (entries 3-6) has norm 2"),
        (pack({"type": "reset", "intrinsics": INTRINSICS, "extrinsics": 2 * np.eye(4)}), "not a rigid transform"),
        (pack(_reset(extrinsics=np.eye(4))), "describe different poses"),
        (pack(_reset(intrinsics=np.array([600.0, 600, 320, 240]))), "principal point (320, 240) lies outside the 32x32 images"),
        (pack(_reset(calib="guess")), "calib must be 7 numbers or the string 'estimated'"),
        (pack(_reset(n_action_steps=99)), "n_action_steps must be an int in [1, 8]"),
        (pack(_reset(seed=-1)), "seed must be an int"),
        (pack(_reset(calib="estimated", calib_noise=0.1)), "calib_noise and calib 'estimated' exclude each other"),
        (pack({"type": "hello", "extra": 1}), "unknown field(s) 'extra' in hello"),
    ]


def test_every_malformed_message_gets_one_error_and_the_session_goes_on(served):
    """Interleave every bad message with a session's valid frames: each gets exactly one error
    reply naming the problem, and the session's actions are those of a session that never saw
    them (its history, queue, noise and calibration untouched)."""
    from websockets.sync.client import connect

    fs = frames(21, 4)
    expected = reference_actions(served["ck"], 21, fs)
    token = Path(served["token"]).read_text().strip()
    with connect(served["url"], additional_headers={"Authorization": f"Bearer {token}"}, compression=None, proxy=None) as ws:
        ws.send(pack({"type": "infer", **fs[0]}))
        assert "no calibration yet: send reset" in unpack(ws.recv(10))["error"]
        ws.send(pack(_reset(seed=21, n_action_steps=1, id=7)))
        r = unpack(ws.recv(10))
        assert r["type"] == "reset" and r["id"] == 7
        got, bad = [], bad_messages(fs[0])
        for k, f in enumerate(fs):
            ws.send(pack({"type": "infer", **f}))
            got.append(unpack(ws.recv(10))["action"].tolist())
            for msg, match in bad[k::len(fs)]:
                ws.send(msg)
                reply = unpack(ws.recv(10))
                assert reply["type"] == "error" and match in reply["error"], (match, reply)
        ws.send(pack({"type": "hello"}))  # nothing else was queued: the next reply is this one's
        assert unpack(ws.recv(10))["type"] == "hello"
    assert got == expected


def test_a_frame_over_the_transport_limit_closes_only_that_connection(served):
    from websockets.exceptions import ConnectionClosed

    with client(served) as bystander:
        bystander.reset(intrinsics=INTRINSICS, calib=CALIB, seed=1)
        before = bystander.infer(**frames(1, 1)[0])
        rude = client(served, retries=0)
        rude._ws.send(b"\x00" * (4 * LIMIT + 10))
        with pytest.raises(ConnectionClosed) as e:
            rude._ws.recv(10)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1009  # message too big
        after = bystander.infer(**frames(1, 2)[1])
        assert not after.reconnected and after.step == before.step + 1


# --------------------------------------------------------------------------- many robots
@pytest.mark.slow  # eight client processes against one server (~9 s): make test-slow, and CI, run it
def test_eight_client_processes_keep_their_own_histories(served, tmp_path):
    procs = [subprocess.Popen([sys.executable, str(HELPERS), served["url"], served["token"], str(seed), "5",
                               str(tmp_path / f"{seed}.json")], stderr=subprocess.PIPE, text=True)  # fmt: skip
             for seed in range(8)]
    for p in procs:
        assert p.wait(120) == 0, p.stderr.read()[-2000:]
    for seed in range(8):
        got = json.loads((tmp_path / f"{seed}.json").read_text())
        assert got == reference_actions(served["ck"], seed, frames(seed, 5)), f"client {seed}"


def _sessions(served, expect: int | None = None, wait_s: float = 10.0) -> int:
    """Sessions open on the server (less this probe's own); with ``expect``, polled until it is
    that (a connection closed elsewhere is freed by the server a moment later)."""
    deadline = time.time() + wait_s
    while True:
        with client(served) as c:
            n = c.hello["sessions"] - 1
        if expect is None or n == expect or time.time() > deadline:
            return n
        time.sleep(0.1)


def test_a_killed_client_frees_its_session(served, tmp_path):
    p = subprocess.Popen([sys.executable, str(HELPERS), served["url"], served["token"], "3", "2", str(tmp_path / "o.json"), "60"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert p.stdout.readline().strip() == "READY", p.stderr.read()[-2000:]
        assert _sessions(served, expect=1) == 1
    finally:
        p.kill()  # SIGKILL mid-episode: no close message, the OS drops the socket
        p.wait()
    assert _sessions(served, expect=0) == 0


def test_client_reconnects_with_a_new_session(served):
    with client(served) as c:
        c.reset(intrinsics=INTRINSICS, calib=CALIB, seed=4)
        fs = frames(4, 3)
        assert c.infer(**fs[0]).step == 0
        c._ws.socket.shutdown(socket.SHUT_RDWR)  # the network drops
        s = c.infer(**fs[1])
        assert s.reconnected and s.step == 0 and c.reconnects == 1  # a new session, its history restarted
        assert not c.infer(**fs[2]).reconnected
    with pytest.raises(ServerError, match="unknown message type"):
        with client(served) as c:
            c.request({"type": "nope"})


# --------------------------------------------------------------------------- security
def test_wrong_or_missing_token_is_refused(served, tmp_path):
    before = _sessions(served, expect=0)
    with pytest.raises(ServerUnavailable, match="HTTP 401"):
        PolicyClient(served["url"], retries=0)
    with pytest.raises(ServerUnavailable, match="HTTP 401"):
        PolicyClient(served["url"], token="s3cret-token-for-testz", retries=0)
    assert _sessions(served) == before
    assert served["proc"].poll() is None


def _read_two_lines(proc, timeout_s: float = 30.0) -> list[str]:
    lines, t0 = [], time.time()
    while len(lines) < 2 and time.time() - t0 < timeout_s:
        line = proc.stdout.readline()
        if line:
            lines.append(line)
    return lines


def test_off_loopback_a_token_is_made_unless_no_auth(served, tmp_path, monkeypatch):
    """`--host 0.0.0.0` without --token-file: a random token, printed once and in a 0600 file
    whose path is printed, and connections without it refused; --no-auth serves anyone."""
    monkeypatch.setenv("ANYVIEW_HOME", str(tmp_path / "home"))
    with running_server("--checkpoint", str(served["ck"]), "--host", "0.0.0.0") as (url, proc):
        assert "token required" in proc.banner
        text = "".join(_read_two_lines(proc))
        files = list((tmp_path / "home").glob("serve-*.token"))
        assert len(files) == 1 and str(files[0]) in text
        assert files[0].stat().st_mode & 0o777 == 0o600
        token = files[0].read_text().strip()
        assert len(token) >= 32 and token in text
        local = url.replace("0.0.0.0", "127.0.0.1")
        with pytest.raises(ServerUnavailable, match="HTTP 401"):
            PolicyClient(local, retries=0)
        with PolicyClient(local, token_file=str(files[0]), retries=0) as c:
            assert c.hello["type"] == "hello"
    with running_server("--checkpoint", str(served["ck"]), "--host", "0.0.0.0", "--no-auth") as (url, proc):
        assert "no token" in proc.banner
        with PolicyClient(url.replace("0.0.0.0", "127.0.0.1"), retries=0) as c:
            assert c.hello["type"] == "hello"
    assert len(list((tmp_path / "home").glob("serve-*.token"))) == 1  # --no-auth wrote none
    r = anyview("serve", "--checkpoint", served["ck"], "--no-auth", "--token-file", served["token"])
    assert r.returncode == 2 and "contradict" in r.stderr


def test_cli_refusals_are_one_line(tmp_path):
    r = anyview("serve", "--checkpoint", tmp_path / "missing.pt")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no checkpoint" in r.stderr
    r = anyview("serve", "--help")
    for flag in ("--checkpoint", "--host", "--port", "--token-file", "--estimator", "--device", "--threads",
                 "--n-action-steps", "--max-message-bytes", "--max-sessions", "--no-ema", "--quiet", "--no-auth"):  # fmt: skip
        assert flag in r.stdout
    assert "127.0.0.1" in r.stdout
