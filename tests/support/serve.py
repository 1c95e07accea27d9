"""A real `pipeline serve` for tests: a subprocess on a free 127.0.0.1 port, its PID kept,
ended by that PID (SIGTERM, then SIGKILL if it does not stop)."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

HOST = "127.0.0.1"
#: The checkout: its pyproject registers `serve` (a project's commands exist only inside it).
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PIPELINE_FAULT", "SPATIAL_EMBEDDINGS_ROOT")}


@dataclass
class Server:
    proc: subprocess.Popen[str]
    url: str
    log: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def client(self, **kw: object) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=30, **kw)  # type: ignore[arg-type]

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.pid, 15)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, 9)
                self.proc.wait(timeout=15)


def _limit_open_files(n: int) -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_NOFILE, (n, n))


def make_store(store: Path, shared_data: Path) -> Path:
    """A store of the paper's released vectors (reference-graph, reference-robocse), by the real importer."""
    from models.store.formats import import_vectors

    src = shared_data / "spatialembeddings"
    import_vectors("spatialembeddings-graph", src, "reference-graph", root=store)
    import_vectors("spatialembeddings-robocse", src, "reference-robocse", root=store)
    return store


def make_kg(root: Path, relations: Path) -> Path:
    """data/kg/ under ``root`` by the real build_kg stage, on params.yaml's kg section."""
    import shutil

    import yaml

    from pipeline.stage import StageContext
    from stages.build_kg import run

    shutil.copytree(relations, root / "data" / "relations")
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    run(StageContext(root=root, params={"kg": params["kg"], "seed": params["seed"]}))
    return root / "data" / "kg"


def start_server(store: Path, kg: Path | None, workdir: Path, *extra: str, timeout: float = 60,
                 open_files: int | None = None) -> Server:
    """``python -m pipeline serve --store STORE [--kg KG] EXTRA`` on a free loopback port, once /healthz answers
    (``open_files``: the server's open-file limit, as `ulimit -n` sets it)."""
    port = free_port()
    args = [sys.executable, "-m", "pipeline", "--project", str(ROOT), "serve", "--host", HOST, "--port", str(port),
            "--store", str(store), "--log-level", "warning", *extra]
    if kg is not None:
        args += ["--kg", str(kg)]
    log = workdir / f"serve-{port}.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(args, cwd=workdir, env=clean_env(), stdout=out, stderr=subprocess.STDOUT, text=True,
                                preexec_fn=None if open_files is None else lambda: _limit_open_files(open_files))
    server = Server(proc, f"http://{HOST}:{port}", log)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"pipeline serve exited {proc.returncode}:\n{log.read_text()}")
        try:
            if httpx.get(f"{server.url}/healthz", timeout=2).status_code == 200:
                return server
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    server.stop()
    raise AssertionError(f"pipeline serve did not answer within {timeout} s:\n{log.read_text()}")
