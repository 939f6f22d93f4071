"""The robot side of `anyview serve`: a small synchronous client.

    from anyview.client import PolicyClient

    with PolicyClient("ws://gpu-box:8000", token_file="~/.anyview-token") as policy:
        print(policy.hello["policy"], policy.hello["observations"])
        policy.reset(intrinsics=K, extrinsics=T_cam_from_base)          # once per episode
        while running:                                                  # 10 Hz
            step = policy.infer(rgb=rgb, depth=depth_mm, state=state)   # one frame per control step
            robot.command(step.action)                                  # 9-D absolute target, base frame

The server keeps the session's observation history and action queue, so send every control
step's frame; ``step.action`` is the action to execute now, ``step.chunk`` the whole predicted
chunk it comes from. A dropped connection is re-opened (``retries`` times, waiting longer each
time) and the last reset is sent again, which starts a new session: its history restarts from
the current frame, and that step says ``reconnected``. Error replies raise :class:`ServerError`;
the session is unchanged by them and can go on.

Needs numpy, msgpack and websockets only (no torch).
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from anyview.errors import AnyviewError
from anyview.serve.protocol import pack, unpack


class ServerError(AnyviewError):
    """The server's error reply to one request (the session is still usable)."""


class ServerUnavailable(AnyviewError):
    """The server could not be reached (or refused the connection: wrong token, full)."""


@dataclass
class Step:
    """The reply to one ``infer``."""

    action: np.ndarray  # [9] execute now: absolute target pose and finger targets, robot base frame
    chunk: np.ndarray  # [horizon, 9] the predicted chunk ``action`` is row ``chunk_index`` of
    chunk_index: int
    new_chunk: bool  # the policy ran for this step (else the action came from the queue)
    step: int  # frames this session has seen before this one
    timing: dict  # server_ms (receipt to reply), wait_ms (model-thread queue), policy_ms
    round_trip_ms: float  # measured here: send to reply
    reconnected: bool = False  # a new session started for this step (history restarted)
    calib_estimate: np.ndarray | None = None  # with calib 'estimated': what the policy was told
    raw: dict = field(default_factory=dict, repr=False)


class PolicyClient:
    def __init__(self, url: str = "ws://127.0.0.1:8000", token: str | None = None, token_file: str | None = None,
                 retries: int = 5, retry_wait_s: float = 0.5, timeout_s: float = 30.0, max_reply_bytes: int = 16 << 20):  # fmt: skip
        """``token`` or ``token_file``: the server's ``--token-file`` secret. ``timeout_s``: the
        longest wait for one reply; a reply that takes longer counts as a dropped connection."""
        if token_file is not None:
            token = Path(token_file).expanduser().read_text().strip()
        self.url, self.token = url, token
        self.retries, self.retry_wait_s, self.timeout_s = int(retries), float(retry_wait_s), float(timeout_s)
        self.max_reply_bytes = int(max_reply_bytes)
        self._ws = None
        self._last_reset: dict | None = None
        self.hello: dict = {}
        self.reconnects = 0
        self._connect()

    # ---------------------------------------------------------------- connection
    def _open(self):
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        # websockets >= 17 asks a connection kept outside a `with` block to say so (legacy=True).
        legacy = {"legacy": True} if "legacy" in inspect.signature(connect).parameters else {}
        try:
            # proxy=None: a robot talks to its server directly, whatever *_PROXY the shell exports.
            return connect(self.url, additional_headers=headers, max_size=self.max_reply_bytes, compression=None,
                           proxy=None, open_timeout=self.timeout_s, ping_interval=10, ping_timeout=10, **legacy)  # fmt: skip
        except InvalidStatus as e:
            code = e.response.status_code
            body = e.response.body.decode(errors="replace").strip() if e.response.body else ""
            raise ServerUnavailable(f"{self.url} refused the connection: HTTP {code} {body}".strip()) from None

    def _connect(self) -> None:
        wait = self.retry_wait_s
        for attempt in range(self.retries + 1):
            try:
                self._ws = self._open()
                self.hello = self._exchange({"type": "hello"})
                return
            except (ServerUnavailable, ServerError):
                raise  # a refusal (token, full) does not get better by asking again
            except Exception as e:  # noqa: BLE001 (OSError, TimeoutError, websockets' ConnectionClosed, InvalidHandshake)
                err = e
            self._drop()
            if attempt < self.retries:
                time.sleep(wait)
                wait = min(2 * wait, 5.0)
        raise ServerUnavailable(f"cannot reach {self.url} after {self.retries + 1} attempts ({type(err).__name__}: {err})")

    def _drop(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 (already broken)
                pass
        self._ws = None

    def _exchange(self, msg: dict) -> dict:
        self._ws.send(pack(msg))
        reply = unpack(self._ws.recv(timeout=self.timeout_s))
        if reply.get("type") == "error":
            raise ServerError(f"server refused {msg.get('type')}: {reply.get('error')}")
        return reply

    def request(self, msg: dict) -> tuple[dict, bool]:
        """Send one message and return (reply, reconnected). A dropped connection is re-opened and
        the last reset replayed (a new session) before the message is sent again."""
        from websockets.exceptions import ConnectionClosed

        reconnected = False
        for attempt in range(2):
            if self._ws is None:
                self._connect()
                if self._last_reset is not None and msg.get("type") != "reset":
                    self._exchange(self._last_reset)
                reconnected, self.reconnects = True, self.reconnects + 1
            try:
                return self._exchange(msg), reconnected
            except (ConnectionClosed, OSError, TimeoutError, EOFError):
                self._drop()
                if attempt == 1:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        """End the session (the server frees it) and the connection."""
        if self._ws is not None:
            try:
                self._exchange({"type": "close"})
            except Exception:  # noqa: BLE001 (closing a broken connection)
                pass
            self._drop()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- the protocol
    def reset(self, intrinsics, extrinsics=None, calib=None, seed: int | None = None, n_action_steps: int | None = None,
              calib_noise: float | None = None) -> dict:  # fmt: skip
        """Start an episode. ``intrinsics`` [fx, fy, cx, cy] of the sent images; the camera as
        ``extrinsics`` (4x4 T_cam_from_base) and/or ``calib`` (7), or ``calib="estimated"`` (a
        server with --estimator). ``seed`` fixes the sampling noise (default: the server draws
        one and reports it); ``calib_noise`` is for evaluation experiments only."""
        msg: dict = {"type": "reset", "intrinsics": _floats(intrinsics)}
        if extrinsics is not None:
            msg["extrinsics"] = _floats(extrinsics)
        if calib is not None:
            msg["calib"] = calib if isinstance(calib, str) else _floats(calib)
        for k, v in (("seed", seed), ("n_action_steps", n_action_steps), ("calib_noise", calib_noise)):
            if v is not None:
                msg[k] = v
        reply, _ = self.request(msg)
        self._last_reset = msg
        return reply

    def infer(self, state, rgb=None, depth=None, object_state=None) -> Step:
        """One control step: ``state`` [9], ``rgb`` uint8 [S,S,3], ``depth`` uint16 mm [S,S]
        (S: ``hello["image_size"]``); ``object_state`` only for privileged (sim-only) policies."""
        msg: dict = {"type": "infer", "state": _floats(state)}
        for k, v in (("rgb", rgb), ("depth", depth), ("object_state", object_state)):
            if v is not None:
                msg[k] = np.asarray(v) if k != "object_state" else _floats(v)
        t0 = time.perf_counter()
        r, reconnected = self.request(msg)
        rtt = 1000 * (time.perf_counter() - t0)
        est = r.get("calib_estimate")
        return Step(np.asarray(r["action"]), np.asarray(r["chunk"]), int(r["chunk_index"]), bool(r["new_chunk"]),
                    int(r["step"]), dict(r["timing"]), rtt, reconnected, None if est is None else np.asarray(est), r)  # fmt: skip


def _floats(a) -> np.ndarray:
    """Float arrays go as they are (float32 stays float32: the server sees the robot's values
    exactly); anything else becomes float64."""
    a = np.asarray(a)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)
