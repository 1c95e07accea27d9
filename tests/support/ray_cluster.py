"""A real Ray cluster of several nodes on this machine, for the tests and benchmarks.

Everything of it runs in a private network namespace (``unshare --net``) that has
only the loopback interface, entered with ``nsenter``: the nodes, and the drivers
the tests start (``LoopbackNet.command``). So every server binds 127.0.0.1, all
traffic stays on it, nothing outside the machine can reach the cluster, and its
ports never collide with another Ray on the machine. Each node is a
``ray start ... --block`` process whose PID is kept; the cluster is ended through
those PIDs and the processes of its namespace (found by PID under /proc), never
with ``ray stop``, which ends every Ray process on the machine, other people's too.

The cluster uses token authentication (Ray's default) with a token of its own in
the work folder, and sends no usage statistics.
"""
from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")


def namespaces_available() -> str | None:
    """None when a private network namespace can be made here, else why not."""
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"cannot make a network namespace (unshare --net: {probe.stderr.strip() or probe.returncode})"
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _netns(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/net")
    except OSError:
        return None


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def _ppid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])


class LoopbackNet:
    """A network namespace with only 127.0.0.1, held by one ``sleep`` process."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        token = self.workdir / "ray-token"
        token.write_text(secrets.token_hex(32))
        token.chmod(0o600)
        self.env = {"RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"}
        self.holder = subprocess.Popen(["unshare", "--net", "sh", "-c", "ip link set lo up && exec sleep infinity"])
        deadline = time.monotonic() + 10
        while not _cmdline(self.holder.pid).startswith("sleep"):
            if self.holder.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the loopback network namespace did not come up")
            time.sleep(0.02)
        self.ns = _netns(self.holder.pid)

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside the namespace (nsenter execs it: the PID is argv's own)."""
        return ["nsenter", f"--net=/proc/{self.holder.pid}/ns/net", "--", *argv]

    def environ(self, base: dict[str, str] | None = None, **extra: str) -> dict[str, str]:
        env = dict(os.environ if base is None else base)
        env.update(self.env)
        env.update(extra)
        return env

    def processes(self) -> dict[int, str]:
        """pid -> command line of every process in the namespace but its holder."""
        found = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit() and int(entry) != self.holder.pid and _netns(int(entry)) == self.ns:
                found[int(entry)] = _cmdline(int(entry))
        return found

    def descendants(self, pid: int) -> list[int]:
        procs = self.processes()
        parents = {p: _ppid(p) for p in procs}
        out, frontier = [], [pid]
        while frontier:
            kids = [p for p, parent in parents.items() if parent in frontier and p not in out]
            out += kids
            frontier = kids
        return out

    def kill_all(self) -> None:
        """SIGKILL every process in the namespace (by PID), then its holder."""
        for _ in range(3):
            procs = self.processes()
            if not procs:
                break
            for pid in procs:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            time.sleep(0.2)
        if self.holder.poll() is None:
            self.holder.kill()
            self.holder.wait()

    def close(self) -> None:
        self.kill_all()


class LoopbackCluster:
    """``nodes`` Ray nodes (the first the head) of ``cpus`` CPUs each, on 127.0.0.1."""

    def __init__(self, workdir: Path, nodes: int = 2, cpus: int = 1, object_store_mb: int = 300) -> None:
        self.net = LoopbackNet(workdir)
        self.workdir = self.net.workdir
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        # Short: Ray's socket paths live under it (a Unix socket path has ~107 bytes).
        self.temp_dir = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))
        self.nodes: list[subprocess.Popen[bytes]] = []
        self.logs: list[Path] = []
        try:
            for i in range(nodes):
                args = ["--head", f"--port={self.port}", "--include-dashboard=false"] if i == 0 else [
                    f"--address={self.address}"]
                self._start_node(i, [*args, "--node-ip-address=127.0.0.1", f"--num-cpus={cpus}",
                                     f"--object-store-memory={object_store_mb * 1024 * 1024}",
                                     "--disable-usage-stats", f"--temp-dir={self.temp_dir}", "--block"])
        except BaseException:
            self.stop()
            raise

    def _start_node(self, i: int, args: list[str], timeout: float = 120) -> None:
        log = self.workdir / f"ray-node{i}.log"
        self.logs.append(log)
        with log.open("wb") as out:
            proc = subprocess.Popen(self.net.command([str(RAY), "start", *args]), env=self.net.environ(),
                                    stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self.nodes.append(proc)
        deadline = time.monotonic() + timeout
        while "Ray runtime started" not in log.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray node {i} did not start:\n{log.read_text(errors='replace')[-3000:]}")
            time.sleep(0.1)

    @property
    def env(self) -> dict[str, str]:
        return self.net.env

    def command(self, argv: Sequence[str]) -> list[str]:
        return self.net.command(argv)

    def environ(self, base: dict[str, str] | None = None, **extra: str) -> dict[str, str]:
        return self.net.environ(base, **extra)

    def raylets(self) -> list[int]:
        return [p for p, cmd in self.net.processes().items() if "/raylet/raylet " in cmd]

    def running_tasks(self, title: str = "ray::run_item") -> list[int]:
        """PIDs of the worker processes running a task now (Ray titles them ray::<function>)."""
        return sorted(p for p, cmd in self.net.processes().items() if cmd.split(" ")[0] == title)

    def kill_head(self) -> None:
        """SIGKILL the head node: its ``ray start``, GCS, raylet and their workers."""
        head = self.nodes[0]
        for pid in [head.pid, *self.net.descendants(head.pid)]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        head.wait()

    def stop(self) -> None:
        """End the nodes through their PIDs (SIGTERM: ``ray start --block`` stops its
        processes), then whatever is left in the namespace."""
        for proc in reversed(self.nodes):
            if proc.poll() is None:
                proc.terminate()
        for proc in self.nodes:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.net.close()
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def __enter__(self) -> LoopbackCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
