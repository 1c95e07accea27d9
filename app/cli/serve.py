"""`pipeline serve`: the knowledge graph and the embedding store as a read-only HTTP service.

A click command, loaded by the ``pipeline`` CLI only when invoked; this module
imports nothing but click and the standard library at first (FastAPI, uvicorn and
the libraries come in when the command runs), so that ``pipeline --help`` stays light.

What it serves: the project's ``artifacts/embeddings`` and ``data/kg`` (the project
around the working folder, ``pipeline --project``, or ``--root DIR``); ``--store`` and
``--kg`` name other folders. It binds 127.0.0.1 unless told otherwise, and a host
other than a loopback address is refused without ``--token-file`` (a file holding
the bearer token every request must send). It binds its socket itself, before it says
it is serving, so a port in use is one line and exit 1. ``--allow-host`` adds Host names
to the loopback ones it answers to; ``--max-connections`` and ``--read-timeout`` are the
connection limits of :mod:`app.serve.connections`.
"""
from __future__ import annotations

import errno
import importlib.util
import ipaddress
import os
import socket
import stat
import sys
from pathlib import Path
from typing import NoReturn

import click

from app.cli.embeddings import project_root
from app.serve.connections import MAX_CONNECTIONS, READ_TIMEOUT, RESERVED_FDS, connection_cap

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
#: Addresses that bind every interface (no one Host name stands for them).
WILDCARDS = ("0.0.0.0", "::", "[::]", "")
#: The packages of the `serve` extra that the command needs.
NEEDS = ("fastapi", "uvicorn")
INSTALL_HINT = ("pip install 'spatial-embeddings[serve]' (in a checkout: .venv/bin/pip install -e '.[serve]'; "
                "`bash scripts/bootstrap.sh test` installs it too)")


def _fail(message: str, code: int = 2) -> NoReturn:
    click.echo(f"error: {message}", err=True)
    sys.exit(code)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def read_token(path: Path) -> str:
    """The bearer token in ``path`` (its first line, stripped); usage error when empty or unreadable."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        _fail(f"--token-file {path}: cannot be read ({exc})")
    lines = text.strip().splitlines()
    token = lines[0].strip() if lines else ""
    if len(token) < 16 or any(c.isspace() for c in token):
        _fail(f"--token-file {path}: the token must be one line of at least 16 characters without spaces")
    if os.stat(path).st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        click.echo(f"note: --token-file {path} is readable by other users (chmod 600 it)", err=True)
    return token


def listen(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port`` and listening, or a one-line error (before anything
    says it is serving)."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                             flags=socket.AI_PASSIVE)[0]
    except socket.gaierror as exc:
        _fail(f"--host {host}: not an address of this machine ({exc.strerror})")
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port left in TIME_WAIT, not one in use
        sock.bind(address)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        hint = (": another process listens there (another `pipeline serve`?); stop it, or pass --port N "
                "(--port 0: any free port)") if exc.errno == errno.EADDRINUSE else ""
        _fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}{hint}", code=1)
    return sock


def allowed_hosts(host: str, extra: tuple[str, ...]) -> tuple[str, ...]:
    """The Host names to answer to: the loopback names, the bound address (unless a
    wildcard), and ``--allow-host`` (``*``: any)."""
    from app.serve.app import ANY_HOST, LOOPBACK_NAMES

    if ANY_HOST in extra:
        return (ANY_HOST,)
    bound = () if host in WILDCARDS else (host.strip("[]").lower(),)
    return tuple(dict.fromkeys((*LOOPBACK_NAMES, *bound, *(h.lower() for h in extra))))


@click.command("serve")
@click.option("--host", default=DEFAULT_HOST, show_default=True,
              help="Address to bind; other than loopback only with --token-file.")
@click.option("--port", type=click.IntRange(0, 65535), default=DEFAULT_PORT, show_default=True,
              help="Port to listen on (0: any free one, printed).")
@click.option("--root", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Project folder whose artifacts/embeddings and data/kg are served (default: the project here).")
@click.option("--store", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Embedding-store folder (default: <root>/artifacts/embeddings).")
@click.option("--kg", "kg_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="KG folder with nodes.parquet and triples.parquet (default: <root>/data/kg).")
@click.option("--token-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="File holding the bearer token every request (but /healthz) must send.")
@click.option("--allow-host", "allow_host", multiple=True, metavar="NAME",
              help="A Host name to answer to besides the loopback names and --host (repeatable; '*': any). "
                   "Other names are refused (400), against DNS rebinding.")
@click.option("--max-connections", type=click.IntRange(1, None), default=MAX_CONNECTIONS, show_default=True,
              help="Open connections at most; one more is answered 503 and closed before it is read.")
@click.option("--read-timeout", type=click.FloatRange(0.1, 3600), default=READ_TIMEOUT, show_default=True,
              help="Seconds a client has to send a whole request (line, headers, body); then 408 and closed.")
@click.option("--log-level", type=click.Choice(["critical", "error", "warning", "info", "debug"]),
              default="info", show_default=True)
@click.option("--access-log/--no-access-log", default=False, show_default=True, help="Log every request.")
@click.pass_context
def serve(ctx: click.Context, host: str, port: int, root: Path | None, store: Path | None, kg_dir: Path | None,
          token_file: Path | None, allow_host: tuple[str, ...], max_connections: int, read_timeout: float,
          log_level: str, access_log: bool) -> None:
    """Serve the KG and the embedding store, read-only, over HTTP (OpenAPI at /docs).

    \b
    pipeline serve                       # http://127.0.0.1:8765/docs
    curl -s localhost:8765/v1/rank -H 'content-type: application/json' \\
      -d '{"model": "deepwalk", "query": "Apple", "candidates": ["Fridge", "Sofa", "CounterTop"]}'
    """
    missing = [m for m in NEEDS if importlib.util.find_spec(m) is None]
    if missing:
        _fail(f"`pipeline serve` needs {' and '.join(missing)}, which are not installed: {INSTALL_HINT}")
    if not is_loopback(host) and token_file is None:
        _fail(f"--host {host} is reachable from other machines: give --token-file FILE (a bearer token "
              f"every request must send), or bind {DEFAULT_HOST}")
    token = read_token(token_file) if token_file is not None else None
    project = root if root is not None else project_root(ctx)
    if project is None and store is None:
        _fail("not inside a project (no params.yaml and pyproject.toml here or above): pass --root PROJECT, "
              "or --store DIR (and --kg DIR)")
    store_dir = store if store is not None else Path(project or ".") / "artifacts" / "embeddings"
    kg = kg_dir if kg_dir is not None else (Path(project) / "data" / "kg" if project is not None else None)
    cap = connection_cap(max_connections)
    if cap < 1:
        _fail(f"the open-file limit leaves no room for connections (ulimit -n: raise it above {RESERVED_FDS})")
    if cap < max_connections:
        click.echo(f"note: --max-connections {max_connections} lowered to {cap}: the open-file limit "
                   f"(ulimit -n) keeps {RESERVED_FDS} descriptors free of connections", err=True)
    sock = listen(host, port)

    import logging

    import uvicorn

    from app.serve.app import ServeConfig, create_app
    from app.serve.connections import ConnectionLimits, http_protocol

    logging.basicConfig(level=log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    app = create_app(ServeConfig(store=store_dir.resolve(), kg=kg.resolve() if kg is not None else None,
                                 token=token, allowed_hosts=allowed_hosts(host, allow_host)))
    config = uvicorn.Config(app, log_level=log_level, access_log=access_log, loop="auto", lifespan="on",
                            http=http_protocol(ConnectionLimits(cap, read_timeout)))
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    click.echo(f"serving {store_dir} and {kg or '(no KG)'} on http://{shown}:{bound} (docs: /docs)", err=True)
    uvicorn.Server(config).run(sockets=[sock])
