"""Load on `pipeline serve`: ``POST /v1/rank`` with 20 candidates at concurrency 32, on loopback.

    .venv/bin/python benchmarks/serve_load.py [--requests 100000] [--concurrency 32] [--seconds 30]
        [--model deepwalk] [--root .] [--client aiohttp|httpx] [--repeats 1] [--stall-seconds 10]

Starts ``python -m pipeline serve`` on a free 127.0.0.1 port (its PID kept, ended by
that PID), serving the project's store (``--root``, default this checkout: run
``pipeline run all`` first), waits for ``/readyz``, warms it up, then a bounded async
client (``--requests`` in all and at most ``--seconds``, whichever comes first; the
loopback address only) sends the requests, each one query type of the 111 and 20
types drawn from the model's names, at ``--concurrency`` in flight. It prints
requests/s, p50/p99 latency, errors (any status but 200, any connection error), the
server's RSS before and after, and the machine's load average; then the floor: the
same rankings through the Python API in this process (``app.serve.rank``). The
client shares the machine's cores with the server (2 on the reference machine).

Then the stall check: small rankings sent one at a time, alone, and then while 1 MiB
batches (1,024 candidates a query, just under the body limit) are sent back to back for
``--stall-seconds``: a large request is answered on a worker thread, so a small one is
not held behind it (it would wait the batch's whole time on the event loop).

Goal: >= 2,000 requests/s, p99 < 20 ms, 0 errors, RSS growth < 10%; beside the batches, a
small request's p99 well under one batch's time.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
HOST = "127.0.0.1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for {pid}")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_server(root: Path, port: int) -> subprocess.Popen[bytes]:
    store, kg = root / "artifacts" / "embeddings", root / "data" / "kg"
    cmd = [sys.executable, "-m", "pipeline", "serve", "--host", HOST, "--port", str(port), "--store", str(store),
           "--kg", str(kg), "--log-level", "warning"]
    proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = proc.stderr.read().decode() if proc.stderr else ""
            raise RuntimeError(f"the server exited {proc.returncode}: {err}")
        try:
            with urllib.request.urlopen(f"http://{HOST}:{port}/readyz", timeout=2) as r:
                if r.status == 200:
                    return proc
        except OSError:
            time.sleep(0.2)
    stop(proc)
    raise RuntimeError("the server was not ready within 60 s")


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def payloads(model: str, names: list[str], queries: list[str], n: int, seed: int = 0) -> list[bytes]:
    rng = random.Random(seed)
    return [json.dumps({"model": model, "query": queries[i % len(queries)], "candidates": rng.sample(names, 20)}
                       ).encode() for i in range(n)]


async def _drive(post, bodies: list[bytes], total: int, concurrency: int, seconds: float
                 ) -> tuple[list[float], int, float]:
    """``concurrency`` workers sending ``bodies`` in turn through ``post(body) -> ok``
    until ``total`` requests or ``seconds``: each request's latency, the errors, the wall time."""
    latencies: list[float] = []
    errors = 0
    sent = 0
    start = time.perf_counter()
    deadline = start + seconds

    async def worker() -> None:
        nonlocal sent, errors
        while sent < total and time.perf_counter() < deadline:
            body = bodies[sent % len(bodies)]
            sent += 1
            t0 = time.perf_counter()
            ok = await post(body)
            latencies.append(time.perf_counter() - t0)
            errors += not ok

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return latencies, errors, time.perf_counter() - start


HEADERS = {"content-type": "application/json"}


async def _load_aiohttp(url: str, bodies: list[bytes], total: int, concurrency: int, seconds: float
                        ) -> tuple[list[float], int, float]:
    import aiohttp

    async with aiohttp.ClientSession(connector=aiohttp.TCPConnector(limit=concurrency)) as session:
        async def post(body: bytes) -> bool:
            try:
                async with session.post(url, data=body, headers=HEADERS) as r:
                    await r.read()
                    return r.status == 200
            except aiohttp.ClientError:
                return False

        return await _drive(post, bodies, total, concurrency, seconds)


async def _load_httpx(url: str, bodies: list[bytes], total: int, concurrency: int, seconds: float
                      ) -> tuple[list[float], int, float]:
    import httpx

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(limits=limits, timeout=10) as client:
        async def post(body: bytes) -> bool:
            try:
                r = await client.post(url, content=body, headers=HEADERS)
                return r.status_code == 200
            except httpx.HTTPError:
                return False

        return await _drive(post, bodies, total, concurrency, seconds)


def load(client: str, url: str, bodies: list[bytes], total: int, concurrency: int, seconds: float
         ) -> tuple[list[float], int, float]:
    run = _load_aiohttp if client == "aiohttp" else _load_httpx
    try:
        import uvloop

        return uvloop.run(run(url, bodies, total, concurrency, seconds))
    except ImportError:
        return asyncio.run(run(url, bodies, total, concurrency, seconds))


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def floor(root: Path, model: str, bodies: list[bytes], n: int) -> dict[str, float]:
    """The same rankings through the Python API, in this process (a warm :class:`Ranker`, as the server holds)."""
    from app.serve.rank import Ranker
    from models.store import load_embeddings

    ranker = Ranker(load_embeddings(model, root=root / "artifacts" / "embeddings"))
    asked = [json.loads(b) for b in bodies[:n]]
    for a in asked:
        ranker.rank(a["query"], a["candidates"])
    times = []
    start = time.perf_counter()
    for a in asked:
        t0 = time.perf_counter()
        ranker.rank(a["query"], a["candidates"])
        times.append(time.perf_counter() - t0)
    elapsed = time.perf_counter() - start
    return {"calls_per_s": len(asked) / elapsed, "p50_ms": 1e3 * pct(times, 0.5), "p99_ms": 1e3 * pct(times, 0.99)}


def big_batch(model: str, names: list[str], queries: list[str], limit: int = 1 << 20, seed: int = 1) -> bytes:
    """A `/v1/rank` batch just under the body limit: queries of 1,024 candidates each."""
    rng = random.Random(seed)
    asked: list[dict[str, Any]] = []
    raw = b""
    while True:
        asked.append({"query": queries[len(asked) % len(queries)],
                      "candidates": [rng.choice(names) for _ in range(1024)]})
        nxt = json.dumps({"model": model, "queries": asked}).encode()
        if len(nxt) > limit:
            return raw
        raw = nxt


def stall(base: str, small: list[bytes], big: bytes, seconds: float) -> dict[str, Any]:
    """Small requests one at a time, alone, then while 1 MiB batches are sent back to back
    (for about ``seconds``, at most 20 batches): their latencies and the batches' times."""
    import threading

    import httpx

    url = f"{base}/v1/rank"

    def small_latencies(until: Any) -> list[float]:
        out = []
        with httpx.Client(timeout=60) as c:
            i = 0
            while until(len(out)):
                t0 = time.perf_counter()
                ok = c.post(url, content=small[i % len(small)], headers=HEADERS).status_code == 200
                out.append(time.perf_counter() - t0)
                i += 1
                if not ok:
                    raise RuntimeError("a small request failed")
        return out

    alone = small_latencies(lambda n: n < 300)
    batch_times: list[float] = []
    running = threading.Event()
    running.set()

    def batches() -> None:
        with httpx.Client(timeout=120) as c:
            start = time.monotonic()
            while time.monotonic() - start < seconds and len(batch_times) < 20:
                t0 = time.perf_counter()
                if c.post(url, content=big, headers=HEADERS).status_code != 200:
                    raise RuntimeError("the batch failed")
                batch_times.append(time.perf_counter() - t0)
        running.clear()

    worker = threading.Thread(target=batches)
    worker.start()
    during = small_latencies(lambda _n: running.is_set())
    worker.join()
    return {"batch_bytes": len(big), "batches": len(batch_times), "batch_s": statistics.median(batch_times),
            "alone_p50_ms": 1e3 * pct(alone, 0.5), "alone_p99_ms": 1e3 * pct(alone, 0.99),
            "during_p50_ms": 1e3 * pct(during, 0.5), "during_p99_ms": 1e3 * pct(during, 0.99),
            "during_max_ms": 1e3 * max(during), "during_n": len(during)}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--requests", type=int, default=100_000)
    ap.add_argument("--concurrency", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=30.0, help="at most this long (the bound of the load)")
    ap.add_argument("--model", default="deepwalk")
    ap.add_argument("--root", type=Path, default=ROOT, help="project whose store and KG are served")
    ap.add_argument("--client", choices=["aiohttp", "httpx"], default=None)
    ap.add_argument("--warmup", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=1, help="load runs on the same server (medians reported)")
    ap.add_argument("--stall-seconds", type=float, default=10.0,
                    help="how long small requests are timed beside 1 MiB batches (0: not at all)")
    args = ap.parse_args(argv)
    if args.seconds > 30:
        ap.error("--seconds: at most 30")
    client = args.client
    if client is None:
        try:
            import aiohttp  # noqa: F401

            client = "aiohttp"
        except ImportError:
            client = "httpx"

    from kg.vocabulary import query_types
    from models.store import load_embeddings

    root = args.root.resolve()
    table = load_embeddings(args.model, root=root / "artifacts" / "embeddings")
    # Query types the model has (a query it lacks is a 404 in the default mode: not what is measured).
    queries = [q for q in query_types() if table.has(q)]
    bodies = payloads(args.model, table.names, queries, 5000)
    port = free_port()
    url = f"http://{HOST}:{port}/v1/rank"
    load_before = os.getloadavg()
    proc = start_server(root, port)
    runs = []
    try:
        load(client, url, bodies, args.warmup, args.concurrency, 10.0)
        rss0 = rss_bytes(proc.pid)
        for _ in range(args.repeats):
            server_cpu, client_cpu = cpu_seconds(proc.pid), time.process_time()
            lat, errors, elapsed = load(client, url, bodies, args.requests, args.concurrency, args.seconds)
            server_cpu, client_cpu = cpu_seconds(proc.pid) - server_cpu, time.process_time() - client_cpu
            n = len(lat)
            runs.append({"requests": n, "errors": errors, "seconds": elapsed, "rps": n / elapsed,
                         "p50_ms": 1e3 * pct(lat, 0.5), "p99_ms": 1e3 * pct(lat, 0.99),
                         "server_cpu_us": 1e6 * server_cpu / n, "client_cpu_us": 1e6 * client_cpu / n,
                         "cpu_share": (server_cpu + client_cpu) / elapsed})
        rss1 = rss_bytes(proc.pid)
        stalled = (stall(f"http://{HOST}:{port}", bodies[:300], big_batch(args.model, table.names, queries),
                         args.stall_seconds) if args.stall_seconds > 0 else None)
    finally:
        stop(proc)
    load_after = os.getloadavg()
    fl = floor(root, args.model, bodies, 5000)
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("rps", "p50_ms", "p99_ms", "server_cpu_us", "client_cpu_us", "cpu_share")}
    # What 2 otherwise idle cores would carry: each request costs server + client CPU time.
    med["rps_if_cores_free"] = (os.cpu_count() or 1) * 1e6 / (med["server_cpu_us"] + med["client_cpu_us"])
    result = {
        "client": client, "concurrency": args.concurrency, "model": f"{table.model}@{table.version}",
        "runs": runs, "median": med, "errors": sum(r["errors"] for r in runs),
        "rss_before_mb": rss0 / 2**20, "rss_after_mb": rss1 / 2**20, "rss_growth": rss1 / rss0 - 1,
        "floor": fl, "cores": os.cpu_count(), "loadavg_before": load_before, "loadavg_after": load_after,
        "stall": stalled,
    }
    for r in runs:
        print(f"{r['requests']:>7} requests in {r['seconds']:.1f} s: {r['rps']:,.0f} requests/s, "
              f"p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, {r['errors']} errors; CPU a request: server "
              f"{r['server_cpu_us']:.0f} us, client {r['client_cpu_us']:.0f} us; the two used "
              f"{r['cpu_share']:.2f} of the {os.cpu_count()} cores")
    print(f"median: {med['rps']:,.0f} requests/s, p50 {med['p50_ms']:.2f} ms, p99 {med['p99_ms']:.2f} ms "
          f"({client}, concurrency {args.concurrency}, {os.cpu_count()} cores shared by client and server)")
    print(f"at that CPU cost, {os.cpu_count()} cores free of other work would carry about "
          f"{med['rps_if_cores_free']:,.0f} requests/s (server and client together)")
    print(f"server RSS {rss0 / 2**20:.1f} MiB -> {rss1 / 2**20:.1f} MiB ({100 * result['rss_growth']:+.1f}%) "
          f"over {sum(r['requests'] for r in runs):,} requests")
    print(f"floor (Python API, in process): {fl['calls_per_s']:,.0f} rankings/s, p50 {fl['p50_ms'] * 1e3:.0f} us, "
          f"p99 {fl['p99_ms'] * 1e3:.0f} us")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}")
    if stalled is not None:
        print(f"beside 1 MiB batches ({stalled['batch_bytes']:,} bytes, {stalled['batches']} sent back to back, "
              f"median {stalled['batch_s']:.2f} s each): a small request p50 {stalled['during_p50_ms']:.1f} ms, "
              f"p99 {stalled['during_p99_ms']:.1f} ms, max {stalled['during_max_ms']:.1f} ms "
              f"({stalled['during_n']} requests); alone p50 {stalled['alone_p50_ms']:.1f} ms, "
              f"p99 {stalled['alone_p99_ms']:.1f} ms")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
