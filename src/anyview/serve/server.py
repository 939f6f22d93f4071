"""`anyview serve`: the websocket server (the `websockets` library, asyncio).

The event loop does the networking, decoding and validation of every connection; the policy
runs in one model thread, one request at a time in arrival order, so a slow prediction never
stalls the pings, error replies or handshakes of other connections, and the arithmetic is that
of a single-threaded evaluator (``--threads``, default 1: bit-identical to ``anyview eval``).

Safety, in the order a connection meets it:
  * the bind address: 127.0.0.1 unless ``--host`` says otherwise;
  * the token (``--token-file``): checked in the HTTP handshake (``Authorization: Bearer``),
    so a connection without it is answered 401 and never gets a session or reaches a parser.
    Off loopback a server always has one: without ``--token-file`` it makes a random token,
    prints it once and writes it to a 0600 file (:func:`new_token_file`) whose path it prints;
    only an explicit ``--no-auth`` serves anyone who reaches the port;
  * ``--max-sessions``: a full server answers 503;
  * message size: a message over ``--max-message-bytes`` gets an error reply and the session
    goes on; the transport refuses a frame over 4x that outright (closing with 1009), so a
    client can never make the server buffer more;
  * every message is validated (anyview.serve.validation) before it touches its session; any
    failure, even a bug, is one error reply to that connection alone.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import itertools
import logging
import os
import secrets
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path

from anyview.errors import BadConfigError
from anyview.serve.protocol import ProtocolError, pack, unpack
from anyview.serve.session import ServedPolicy, Session
from anyview.serve.validation import ObservationSpec, check_fields, parse_infer, parse_reset, parse_type

log = logging.getLogger("anyview.serve")
TRANSPORT_FACTOR = 4  # frames up to this many times the message limit get an error reply, larger ones a 1009 close


@dataclass
class ServeConfig:
    checkpoint: str
    host: str = "127.0.0.1"
    port: int = 8000
    token_file: str | None = None
    no_auth: bool = False  # off loopback without token_file: serve anyone (else a token is generated)
    estimator: str | None = None
    device: str = "auto"  # auto: cuda when there is one, else cpu
    threads: int = 1  # torch intra-op threads of the model thread (the evaluator uses 1)
    n_action_steps: int | None = None  # None: the policy's own (policy.n_action_steps)
    max_message_bytes: int | None = None  # None: default_message_limit of the policy's image size
    max_sessions: int = 32
    use_ema: bool = True


def read_token(path: str | Path) -> str:
    """The shared secret of ``--token-file``: the file's text, surrounding whitespace stripped."""
    p = Path(path)
    try:
        token = p.read_text().strip()
    except OSError as e:
        raise BadConfigError(f"--token-file {p}: cannot read it ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise BadConfigError(f"--token-file {p}: not a text file") from None
    if len(token) < 16 or any(c.isspace() for c in token):
        raise BadConfigError(f"--token-file {p}: the token must be one word of at least 16 characters "
                             "(e.g. `python -c 'import secrets; print(secrets.token_urlsafe(32))' > FILE`)")  # fmt: skip
    return token


def token_dir() -> Path:
    """Where generated tokens are written: ``$ANYVIEW_HOME`` or ``~/.anyview``."""
    return Path(os.environ.get("ANYVIEW_HOME") or Path.home() / ".anyview")


def new_token_file() -> tuple[str, Path]:
    """A random token (32 bytes, URL-safe) and the new file holding it, readable by this user only
    (created 0600, never overwriting one: the name carries this process's id)."""
    token = secrets.token_urlsafe(32)
    d = token_dir()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        path = d / f"serve-{os.getpid()}.token"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        raise BadConfigError(f"cannot write a token file under {d} ({e.strerror or e}); pass --token-file, "
                             "or set ANYVIEW_HOME to a writable folder") from None  # fmt: skip
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    return token, path


def default_message_limit(spec: ObservationSpec) -> int:
    """Four times the largest valid ``infer`` (rgb + depth + small arrays), at least 1 MiB."""
    frame = spec.image_size**2 * 5 if spec.images else 0
    return max(1 << 20, 4 * (frame + 4096))


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _request_id(msg: dict) -> int | str | None:
    """A client's ``id`` is echoed in the reply when it is a small int or short string."""
    rid = msg.get("id")
    return rid if (type(rid) is int or (isinstance(rid, str) and len(rid) <= 64)) else None


class PolicyServer:
    def __init__(self, served: ServedPolicy, token: str | None, max_message_bytes: int, max_sessions: int) -> None:
        self.served = served
        self.token = token
        self.max_message_bytes = int(max_message_bytes)
        self.max_sessions = int(max_sessions)
        self.sessions: dict[int, Session] = {}
        self._ids = itertools.count(1)
        self._model = ThreadPoolExecutor(1, thread_name_prefix="anyview-model")

    # ---------------------------------------------------------------- handshake
    def process_request(self, connection, request):
        """Runs before a connection becomes a websocket: refusals cost no session, no parsing."""
        peer = connection.remote_address
        if self.token is not None:
            got = request.headers.get("Authorization", "")
            if not hmac.compare_digest(got.encode(), f"Bearer {self.token}".encode()):
                log.warning("refused %s: %s token", peer, "wrong" if got else "no")
                return connection.respond(HTTPStatus.UNAUTHORIZED, "a valid token is required: Authorization: Bearer <token>\n")
        if len(self.sessions) >= self.max_sessions:
            log.warning("refused %s: %d sessions open (--max-sessions)", peer, len(self.sessions))
            return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE, f"server full: {self.max_sessions} sessions open\n")
        return None

    # ---------------------------------------------------------------- a connection
    async def handler(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        sid = next(self._ids)
        session = self.sessions[sid] = Session(self.served, sid)
        log.info("session %d opened (%s); %d open", sid, ws.remote_address, len(self.sessions))
        how = "closed by the client"
        try:
            async for raw in ws:
                reply, done = await self.reply(session, raw, time.perf_counter())
                await ws.send(pack(reply))
                if done:
                    break
        except ConnectionClosed:
            how = "connection lost"
        finally:
            # A client killed mid-episode lands here too: its session and history go with it.
            self.sessions.pop(sid, None)
            log.info("session %d %s after %d steps; %d open", sid, how, session.steps, len(self.sessions))

    async def reply(self, session: Session, raw: bytes | str, t_in: float) -> tuple[dict, bool]:
        """The one reply to one message, and whether the connection ends after it."""
        kind, rid, done = None, None, False
        try:
            if len(raw) > self.max_message_bytes:
                raise ProtocolError(f"message of {len(raw)} bytes exceeds the server's limit of {self.max_message_bytes} "
                                    "bytes (--max-message-bytes)")  # fmt: skip
            msg = unpack(raw)
            rid, kind = _request_id(msg), parse_type(msg)
            if kind == "hello":
                check_fields(msg, ())
                reply = self.hello()
            elif kind == "reset":
                reply = session.reset(parse_reset(msg, self.served.spec, self.served.horizon))
            elif kind == "infer":
                frame = parse_infer(msg, self.served.spec)
                t_queued = time.perf_counter()
                reply, t_start = await asyncio.get_running_loop().run_in_executor(self._model, _timed, session.infer, frame)
                reply["timing"] = {"server_ms": 1000 * (time.perf_counter() - t_in), "wait_ms": 1000 * (t_start - t_queued),
                                   "policy_ms": reply.pop("policy_ms")}  # fmt: skip
            else:  # close
                check_fields(msg, ())
                reply, done = {"type": "close", "session": session.id}, True
                self.sessions.pop(session.id, None)  # freed before the client hears so (a new hello counts it gone)
        except ProtocolError as e:
            log.info("session %d: %s refused: %s", session.id, kind or "message", e)
            reply = {"type": "error", "error": str(e), "request": kind}
        except Exception as e:  # noqa: BLE001 (a bug must cost one reply, not the server)
            log.exception("session %d: internal error in %s", session.id, kind)
            reply = {"type": "error", "error": f"internal error in {kind}: {type(e).__name__}: {e}", "request": kind}
        if rid is not None:
            reply["id"] = rid
        return reply, done

    def hello(self) -> dict:
        return {**self.served.hello(), "sessions": len(self.sessions), "max_sessions": self.max_sessions,
                "max_message_bytes": self.max_message_bytes}  # fmt: skip

    # ---------------------------------------------------------------- serving
    async def serve(self, host: str, port: int, on_ready=None) -> None:
        """Serve until SIGINT or SIGTERM. ``on_ready`` gets the bound (host, port) pairs."""
        from websockets.asyncio.server import serve

        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        async with serve(
            self.handler, host, port, process_request=self.process_request,
            max_size=TRANSPORT_FACTOR * self.max_message_bytes, max_queue=4,
            compression=None,  # frames are mostly images: deflate costs CPU and opens a decompression bomb
            ping_interval=10, ping_timeout=10,  # a robot that vanished without a FIN frees its session in ~20 s
        ) as server:  # fmt: skip
            if on_ready is not None:
                on_ready([s.getsockname()[:2] for s in server.sockets])
            await stop.wait()
        self._model.shutdown(wait=True)


def _timed(fn, *args):
    """``fn(*args)`` and the time it started (the model thread's queue wait ends there)."""
    t = time.perf_counter()
    return fn(*args), t


# ---------------------------------------------------------------- the command
def run(cfg: ServeConfig) -> int:
    import torch

    from anyview.serve.session import load_served

    if not 0 <= cfg.port <= 65535:
        raise BadConfigError(f"--port must be in [0, 65535], got {cfg.port}")
    for name, v in (("--threads", cfg.threads), ("--max-sessions", cfg.max_sessions)):
        if v < 1:
            raise BadConfigError(f"{name} must be >= 1, got {v}")
    if cfg.max_message_bytes is not None and cfg.max_message_bytes < 1024:
        raise BadConfigError(f"--max-message-bytes must be >= 1024, got {cfg.max_message_bytes}")
    if cfg.no_auth and cfg.token_file:
        raise BadConfigError("--no-auth and --token-file contradict each other: pass one")
    token = read_token(cfg.token_file) if cfg.token_file else None
    device = ("cuda" if torch.cuda.is_available() else "cpu") if cfg.device == "auto" else cfg.device
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise BadConfigError(f"--device {device}: no CUDA device here")
    torch.set_num_threads(cfg.threads)
    served = load_served(cfg.checkpoint, cfg.estimator, device, cfg.n_action_steps, cfg.use_ema)
    limit = cfg.max_message_bytes or default_message_limit(served.spec)
    generated = None
    if token is None and not is_loopback(cfg.host):
        if cfg.no_auth:
            log.warning("listening on %s with --no-auth: anyone who reaches this port can drive the robot", cfg.host)
        else:  # secure by default: off this machine, a token nobody chose is better than none
            token, generated = new_token_file()
    server = PolicyServer(served, token, limit, cfg.max_sessions)

    def ready(addrs: list) -> None:
        urls = ", ".join(f"ws://{h}:{p}" if ":" not in h else f"ws://[{h}]:{p}" for h, p in addrs)
        print(f"anyview serve: {served.describe['policy']} ({served.hello()['task'] or 'no task'}, n_obs {served.n_obs}, "
              f"horizon {served.horizon}, {served.spec.image_size} px) on {urls}; "
              f"{'token required' if token else 'no token'}; messages up to {limit} bytes; "
              f"{device}, {cfg.threads} thread(s)", flush=True)  # fmt: skip
        if generated is not None:  # printed once, after the banner (whose first line tools parse)
            print(f"anyview serve: no --token-file off loopback, so a new token was made: {token}\n"
                  f"anyview serve: it is in {generated} (mode 0600); clients pass --token-file {generated}", flush=True)  # fmt: skip

    try:
        asyncio.run(server.serve(cfg.host, cfg.port, ready))
    except OSError as e:
        raise BadConfigError(f"cannot listen on {cfg.host}:{cfg.port}: {e.strerror or e}") from None
    return 0


def run_cli(args) -> int:
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="anyview serve: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    return run(ServeConfig(
        checkpoint=args.checkpoint, host=args.host, port=args.port, token_file=args.token_file, no_auth=args.no_auth, estimator=args.estimator,
        device=args.device, threads=args.threads, n_action_steps=args.n_action_steps,
        max_message_bytes=args.max_message_bytes, max_sessions=args.max_sessions, use_ema=not args.no_ema,
    ))  # fmt: skip
