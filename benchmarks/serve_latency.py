"""Round-trip latency of `anyview serve` under 1, 4 and 16 robots, against in-process inference.

    python benchmarks/serve_latency.py [--checkpoint RUN] [--preset cpu] [--policy cal_dp]
                                       [--clients 1,4,16] [--duration 5] [--threads 1]
                                       [--max-clients 64] [--out outputs/bench/serve_latency.json]

Without ``--checkpoint`` an untrained policy of the preset's shape is served (latency does not
depend on the weights). In one run it measures:
  * the in-process ``policy.predict_action`` time of that checkpoint (batch 1, ``--threads``
    torch threads, the server's setting), before the server starts, so nothing competes;
  * the round trip (client send to reply) of ``infer`` for N concurrent clients, each its own
    process on loopback and each paced at 10 Hz (the paper's control rate), with
    ``n_action_steps=1`` so every request runs the policy: the latency a robot waits for a new
    chunk. Percentiles p50 / p95 / p99 over all requests after the first of each client;
  * the largest number of clients the server holds at 10 Hz: every client keeps >= 9.5 Hz
    (and, stricter, the p99 round trip stays under the 100 ms period). Found by doubling then
    bisecting, once with the policy on every step (``n_action_steps=1``) and once with the
    default 8 (a prediction every 8th step; clients start at random phases, as independent
    robots would).
Also in-process predict_action paced at 10 Hz (idle between calls, as a server of a 10 Hz robot
is): on a busy CPU a call after a sleep is slower than back-to-back calls, and that, not the
back-to-back time, is what the served round trip should be compared with.
Clients run on the same machine as the server, so on a small CPU they compete with it: the
numbers are an upper bound for a robot computer on the network. Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PERIOD_S = 0.1  # 10 Hz
HOLD_HZ = 9.5


def percentiles(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, float)
    if a.size == 0:
        return {"n": 0}
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()), "n": int(a.size)}  # fmt: skip


def make_checkpoint(preset: str, policy: str, path: Path) -> Path:
    import torch

    from anyview.data.dataset import Normalizer
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.train import TrainConfig, export_checkpoint, load_preset

    cfg = TrainConfig.from_dict(load_preset(preset))
    rng = np.random.default_rng(0)
    norm = Normalizer.fit({"state": rng.random((100, 9)) * 2 - 1, "action": rng.random((100, 9)) * 2 - 1})
    torch.manual_seed(0)
    pol = make_policy(PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": policy}), norm).eval()
    return export_checkpoint(pol, path)


def frame(size: int, rng: np.random.Generator) -> dict:
    state = np.concatenate([rng.uniform(-0.3, 0.3, 3), [0.0, 1.0, 0.0, 0.0], rng.uniform(0, 0.04, 2)]).astype(np.float32)
    return {"state": state, "rgb": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "depth": rng.integers(300, 2000, (size, size), dtype=np.uint16)}  # fmt: skip


def camera(size: int) -> dict:
    return {"intrinsics": np.array([1.2 * size, 1.2 * size, (size - 1) / 2, (size - 1) / 2], np.float32),
            "calib": np.array([0.1, -0.2, 1.5, 0.0, 1.0, 0.0, 0.0], np.float32)}  # fmt: skip


def in_process(checkpoint: Path, threads: int, repeats: int, paced: bool = False) -> dict:
    """predict_action of the checkpoint on a random history, batch 1, as the evaluator calls it;
    ``paced``: one call per 100 ms, as the server sees a 10 Hz robot (idle between calls, so
    caches and the CPU cool down as they do in the server)."""
    import torch

    from anyview.evaluation.agents import history_batch
    from anyview.train import load_policy

    torch.set_num_threads(threads)
    pol = load_policy(checkpoint)
    size, n_obs = pol.config.image_size, pol.config.n_obs
    rng = np.random.default_rng(0)
    cam = camera(size)
    batch = history_batch([{**frame(size, rng), **cam} for _ in range(n_obs)], cam["calib"])
    ts = []
    with torch.inference_mode():
        for k in range(repeats + 3):
            t0 = time.perf_counter()
            pol.predict_action(batch, generator=torch.Generator().manual_seed(k))
            if k >= 3:  # the first calls warm caches
                ts.append(1000 * (time.perf_counter() - t0))
            if paced:
                time.sleep(max(0.0, PERIOD_S - (time.perf_counter() - t0)))
    return percentiles(ts)


# --------------------------------------------------------------------------- client processes
def client_worker(url: str, index: int, n_action_steps: int, duration_s: float, offset_s: float, ready, go, results) -> None:
    """One robot: connects and resets, waits for ``go``, then sends a frame every 100 ms (or at
    once when the previous reply came late) for ``duration_s``."""
    from anyview.client import PolicyClient

    rng = np.random.default_rng(index)
    client = PolicyClient(url, timeout_s=60)
    size = client.hello["image_size"]
    client.reset(seed=index, n_action_steps=n_action_steps, **camera(size))
    fs = [frame(size, rng) for _ in range(8)]
    ready.put(index)
    go.wait()
    time.sleep(offset_s)
    t0 = time.perf_counter()
    rtt, server, policy, wait, chunk = [], [], [], [], []
    k = 0
    next_t = t0
    while time.perf_counter() - t0 < duration_s:
        s = client.infer(**fs[k % len(fs)])
        rtt.append(s.round_trip_ms)
        server.append(s.timing["server_ms"])
        policy.append(s.timing["policy_ms"])
        wait.append(s.timing["wait_ms"])
        chunk.append(s.new_chunk)
        k += 1
        next_t = max(next_t + PERIOD_S, time.perf_counter())  # late: send now, never a burst to catch up
        time.sleep(max(0.0, next_t - time.perf_counter()))
    elapsed = time.perf_counter() - t0
    client.close()
    results.put({"index": index, "hz": k / elapsed, "rtt": rtt[1:], "server": server[1:], "policy": policy[1:],
                 "wait": wait[1:], "new_chunk": chunk[1:]})  # fmt: skip


def trial(url: str, n: int, n_action_steps: int, duration_s: float) -> dict:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ready, results, go = ctx.Queue(), ctx.Queue(), ctx.Event()
    rng = np.random.default_rng(n)
    # Independent robots: random phases within a chunk's span, so their predictions do not all collide.
    offsets = rng.uniform(0, n_action_steps * PERIOD_S, n) if n_action_steps > 1 else rng.uniform(0, PERIOD_S, n)
    procs = [ctx.Process(target=client_worker, args=(url, i, n_action_steps, duration_s, float(offsets[i]), ready, go, results))
             for i in range(n)]  # fmt: skip
    for p in procs:
        p.start()
    for _ in range(n):
        ready.get(timeout=300)
    go.set()
    rows = [results.get(timeout=duration_s + 300) for _ in range(n)]
    for p in procs:
        p.join(30)
    rtt = [x for r in rows for x in r["rtt"]]
    predicted = [x for r in rows for x, c in zip(r["rtt"], r["new_chunk"]) if c]
    queued = [x for r in rows for x, c in zip(r["rtt"], r["new_chunk"]) if not c]
    hz = [r["hz"] for r in rows]
    out = {
        "clients": n, "n_action_steps": n_action_steps,
        "round_trip_ms": percentiles(rtt),
        "round_trip_ms_predicting": percentiles(predicted),  # requests that ran the policy
        "round_trip_ms_queued": percentiles(queued),  # answered from the queue: transport, codec, validation
        "server_ms": percentiles([x for r in rows for x in r["server"]]),
        "policy_ms": percentiles([x for r in rows for x, c in zip(r["policy"], r["new_chunk"]) if c]),
        "wait_ms": percentiles([x for r in rows for x in r["wait"]]),  # queued behind other sessions
        "achieved_hz": {"min": float(min(hz)), "mean": float(np.mean(hz))},
    }  # fmt: skip
    return out


def capacity(url: str, n_action_steps: int, duration_s: float, max_clients: int, log) -> dict:
    """The largest client count that holds 10 Hz, by two criteria: the rate alone (every client
    gets >= 9.5 replies a second) and the rate with a p99 round trip under the 100 ms period (no
    control step waits past its period). Doubling, then bisection; trials are shared."""
    tried: dict[int, dict] = {}

    def run(n: int) -> dict:
        if n not in tried:
            r = trial(url, n, n_action_steps, duration_s)
            q = r["round_trip_ms_queued"]
            tried[n] = {"hz_min": r["achieved_hz"]["min"], "p99_ms": r["round_trip_ms"]["p99"],
                        "p50_ms": r["round_trip_ms"]["p50"], "queued_p50_ms": q.get("p50")}  # fmt: skip
            log(f"  capacity n_action_steps={n_action_steps}: {n:3d} clients -> min {tried[n]['hz_min']:.2f} Hz, "
                f"p50 {tried[n]['p50_ms']:.1f} ms, p99 {tried[n]['p99_ms']:.1f} ms"
                + (f", queue-answered p50 {q['p50']:.2f} ms" if q.get("n") else ""))  # fmt: skip
        return tried[n]

    def search(holds) -> int:
        lo, hi, n = 0, None, 1
        while n <= max_clients:
            if holds(run(n)):
                lo, n = n, 2 * n
            else:
                hi = n
                break
        hi = max_clients + 1 if hi is None else hi
        while hi - lo > 1 and lo < max_clients:
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if holds(run(mid)) else (lo, mid)
        return lo

    rate = search(lambda t: t["hz_min"] >= HOLD_HZ)
    strict = search(lambda t: t["hz_min"] >= HOLD_HZ and t["p99_ms"] < 1000 * PERIOD_S)
    return {"rate": rate, "rate_and_p99": strict, "capped_at": max_clients, "tried": {str(k): v for k, v in sorted(tried.items())}}


# --------------------------------------------------------------------------- the run
def start_server(checkpoint: Path, threads: int, max_sessions: int) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "anyview", "serve", "--checkpoint", str(checkpoint), "--port", "0", "--device", "cpu",
           "--threads", str(threads), "--max-sessions", str(max_sessions), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": str(threads)})
    line = proc.stdout.readline()
    m = re.search(r"ws://[\d.]+:\d+", line)
    if not m:
        proc.kill()
        raise SystemExit(f"error: the server did not start: {line!r}")
    return proc, m.group(0)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", help="a checkpoint or run to serve (default: an untrained --policy of --preset's shape)")
    ap.add_argument("--preset", default="cpu", help="training preset whose policy shape is served (default: cpu)")
    ap.add_argument("--policy", default="cal_dp", help="policy of the untrained checkpoint (default: cal_dp)")
    ap.add_argument("--clients", default="1,4,16", help="concurrent client counts of the latency table (default: 1,4,16)")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds each client sends frames per trial (default: 5)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads, in-process and in the server (default: 1)")
    ap.add_argument("--repeats", type=int, default=50, help="timed in-process predictions (default: 50)")
    ap.add_argument("--max-clients", type=int, default=64, help="upper end of the capacity search (default: 64)")
    ap.add_argument("--no-capacity", action="store_true", help="skip the capacity search")
    ap.add_argument("--out", default="outputs/bench/serve_latency.json", help="output JSON")
    args = ap.parse_args(argv)

    def log(msg: str) -> None:
        print(msg, flush=True)

    tmp = tempfile.TemporaryDirectory()
    ck = Path(args.checkpoint) if args.checkpoint else make_checkpoint(args.preset, args.policy, Path(tmp.name) / "ck.pt")
    res = {"benchmark": "serve_latency", "cpus": os.cpu_count(), "load_avg_at_start": list(os.getloadavg()),
           "checkpoint": str(args.checkpoint or f"untrained {args.policy}, preset {args.preset}"), "threads": args.threads,
           "device": "cpu", "transport": "websocket over loopback, msgpack", "rate_hz": 1 / PERIOD_S}  # fmt: skip
    res["in_process_predict_action_ms"] = ip = in_process(ck, args.threads, args.repeats)
    res["in_process_predict_action_ms_paced_10hz"] = ipp = in_process(ck, args.threads, args.repeats, paced=True)
    log(f"in-process predict_action: p50 {ip['p50']:.1f} ms, p95 {ip['p95']:.1f}, p99 {ip['p99']:.1f} back to back; "
        f"p50 {ipp['p50']:.1f} ms, p95 {ipp['p95']:.1f}, p99 {ipp['p99']:.1f} paced at 10 Hz")
    counts = [int(c) for c in args.clients.split(",")]
    proc, url = start_server(ck, args.threads, max(max(counts), args.max_clients) + 4)
    try:
        res["latency"] = []
        for n in counts:
            r = trial(url, n, 1, args.duration)
            res["latency"].append(r)
            rt = r["round_trip_ms"]
            log(f"{n:3d} clients (policy every step): round trip p50 {rt['p50']:.1f} ms, p95 {rt['p95']:.1f}, "
                f"p99 {rt['p99']:.1f}; server policy p50 {r['policy_ms']['p50']:.1f} ms, queue wait p50 "
                f"{r['wait_ms']['p50']:.1f} ms; {r['achieved_hz']['min']:.2f}-{r['achieved_hz']['mean']:.2f} Hz per client")  # fmt: skip
        one = res["latency"][0] if counts[0] == 1 else None
        if one:
            # what serving adds to a 10 Hz robot's wait for a chunk: transport, codec, validation
            res["overhead_ms_p50_one_client"] = one["round_trip_ms"]["p50"] - ipp["p50"]
        if not args.no_capacity:
            res["max_clients_at_10hz"] = {
                "criteria": {"rate": f"every client >= {HOLD_HZ} Hz",
                             "rate_and_p99": f"and the p99 round trip < {1000 * PERIOD_S:.0f} ms"},
                "policy_every_step": capacity(url, 1, args.duration, args.max_clients, log),
                "n_action_steps_8": capacity(url, 8, args.duration, args.max_clients, log),
            }
            c = res["max_clients_at_10hz"]
            for k, v in c.items():
                if k != "criteria":
                    log(f"max clients at 10 Hz, {k}: {v['rate']} by rate, {v['rate_and_p99']} with p99 < 100 ms")
    finally:
        proc.terminate()
        proc.wait(30)
        tmp.cleanup()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    log(f"wrote {out}")


if __name__ == "__main__":
    main()
