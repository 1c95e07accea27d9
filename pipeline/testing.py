"""A throwaway 6-stage project for the engine's tests and benchmark.

``write_toy_project(root)`` lays out a complete project (pyproject.toml with
``[tool.pipeline]``, params.yaml, a stage package, an input file). Its stages use
only the standard library, so running them costs milliseconds::

    raw/input.txt --prepare--> data/prepared.txt --split--> data/split/ --count--> data/count.json --+
                 \\--other--> data/other.txt ----------------------------------------------------+
                                                                                                  |
                                                   summary.txt <--summary-- reports/ <--report----+

Stages misbehave on request through environment variables naming a stage:
``TOY_FAIL`` (raise after writing part of the output), ``TOY_INTERRUPT`` (raise
KeyboardInterrupt), ``TOY_SLEEP`` (touch ``$TOY_MARKER`` then sleep
``$TOY_SLEEP_SECONDS``, default 60), ``TOY_SKIP_OUT`` (return without writing),
``TOY_BAD_INPUT`` (raise an input error: a user error, reported without a traceback). The project registers one CLI
command (``pipeline toy-hello``) and one whose module does not exist (``ghost``).
"""
from __future__ import annotations

import textwrap
from pathlib import Path

PACKAGE = "toystages"

_COMMON = '''
import json
import os
import time
from pathlib import Path

from pipeline.stage import StageContext


class ToyInputError(ValueError):
    user_error = True


def misbehave(name: str, partial: Path | None = None) -> None:
    """Test hooks: fail / stall / interrupt on request (see pipeline/testing.py)."""
    if partial is not None and os.environ.get("TOY_FAIL") == name:
        partial.write_text("half-written")
        raise RuntimeError(f"toy stage {name} failed on purpose")
    if os.environ.get("TOY_INTERRUPT") == name:
        raise KeyboardInterrupt
    if partial is not None and os.environ.get("TOY_DISK_FULL") == name:
        partial.write_text("half-written")
        with open("/dev/full", "w") as full:  # the kernel's own ENOSPC
            full.write("x" * 65536)
            full.flush()
    if os.environ.get("TOY_HUGE") == name:
        bytearray(1 << 60)  # a real allocation no machine can satisfy: MemoryError
    if os.environ.get("TOY_BAD_INPUT") == name:
        raise ToyInputError(f"raw/input.txt: stage {name!r} cannot read it")
    if os.environ.get("TOY_SLEEP") == name:
        if partial is not None:
            partial.write_text("half-written")
        Path(os.environ["TOY_MARKER"]).write_text(str(os.getpid()))
        time.sleep(float(os.environ.get("TOY_SLEEP_SECONDS", "60")))
'''

_STAGES = {
    "prepare": '''
def run(ctx: StageContext) -> None:
    out = ctx.out("data/prepared.txt")
    misbehave("prepare", out)
    if os.environ.get("TOY_SKIP_OUT") == "prepare":
        return
    from .scaling import scale  # function-local and relative: the engine still sees it

    factor = ctx.param("a.scale")
    lines = ctx.dep("raw/input.txt").read_text().split()
    out.write_text("\\n".join(str(scale(int(x), factor)) for x in lines) + "\\n")
''',
    "split": '''
def run(ctx: StageContext) -> None:
    folder = ctx.out("data/split/")
    misbehave("split", folder / "part-0.txt")
    values = [int(x) for x in ctx.dep("data/prepared.txt").read_text().split()]
    offset = ctx.param("b.offset")
    for i, v in enumerate(values):
        (folder / f"part-{i}.txt").write_text(str(v + offset) + "\\n")
    (folder / "sub").mkdir()
    (folder / "sub" / "n.txt").write_text(str(len(values)))
    ctx.out("data/split/metrics.json").write_text(json.dumps({"parts": len(values)}))
''',
    "count": '''
def run(ctx: StageContext) -> None:
    out = ctx.out("data/count.json")
    misbehave("count", out)
    folder = ctx.dep("data/split/")
    total = sum(int(p.read_text()) for p in sorted(folder.glob("part-*.txt")))
    out.write_text(json.dumps({"total": total}))
''',
    "other": '''
def run(ctx: StageContext) -> None:
    out = ctx.out("data/other.txt")
    misbehave("other", out)
    out.write_text(ctx.dep("raw/input.txt").read_text().upper())
''',
    "report": '''
def run(ctx: StageContext) -> None:
    folder = ctx.out("reports/")
    misbehave("report", folder / "report.md")
    total = json.loads(ctx.dep("data/count.json").read_text())["total"]
    other = ctx.dep("data/other.txt").read_text()
    (folder / "report.md").write_text(f"total {total} seed {ctx.param('seed')}\\n{other}")
''',
    "summary": '''
def run(ctx: StageContext) -> None:
    out = ctx.out("summary.txt")
    misbehave("summary", out)
    out.write_text(ctx.dep("reports/report.md").read_text().splitlines()[0] + "\\n")
''',
}

_SCALING = '''
def scale(value: int, factor: int) -> int:
    return value * factor
'''

_REGISTRY = '''
from pipeline.stage import StageSpec

P = "{pkg}"
STAGES = [
    StageSpec("prepare", f"{{P}}.prepare:run", deps=("raw/input.txt",), outs=("data/prepared.txt",),
              params=("a.scale",), description="scale the input"),
    StageSpec("split", f"{{P}}.split:run", deps=("data/prepared.txt",), outs=("data/split/",),
              params=("b",), metrics=("data/split/metrics.json",)),
    StageSpec("count", f"{{P}}.count:run", deps=("data/split/",), outs=("data/count.json",),
              metrics=("data/count.json",)),
    StageSpec("other", f"{{P}}.other:run", deps=("raw/input.txt",), outs=("data/other.txt",)),
    StageSpec("report", f"{{P}}.report:run", deps=("data/count.json", "data/other.txt"), outs=("reports/",),
              params=("seed",), plots=("reports/report.md",)),
    StageSpec("summary", f"{{P}}.summary:run", deps=("reports/",), outs=("summary.txt",)),
]
'''

_PARAMS = """\
# Toy project params.
seed: 7
a:
  scale: 2     # multiplies every input number
  unused: x    # no stage reads it
b:
  offset: 1
"""

_CLI = '''
import click


@click.command()
@click.argument("name", default="world")
@click.pass_context
def toy_hello(ctx: click.Context, name: str) -> None:
    """Greet NAME from the project root (a command the project registers)."""
    click.echo(f"hello {name} from {ctx.obj['find_root']().name}")


@click.command()
@click.pass_context
def toy_touch(ctx: click.Context) -> None:
    """Change an output by hand, holding the run lock (as an import into a store does)."""
    with ctx.obj["run_lock"](wait=False):
        (ctx.obj["find_root"]() / "data" / "other.txt").write_text("touched\\n")
'''

_PYPROJECT = """\
[project]
name = "toy-project"
version = "0"

[tool.pipeline]
stages = "{pkg}.registry:STAGES"
commands = ["{pkg}.cli:toy_hello", "{pkg}.cli:toy_touch", "{pkg}.no_such_module:ghost"]
"""


def write_toy_project(root: Path, package: str = PACKAGE) -> Path:
    """Write the toy project into ``root`` (created); returns ``root``."""
    pkg = root / package
    pkg.mkdir(parents=True, exist_ok=True)
    (root / "raw").mkdir(exist_ok=True)
    (root / "raw" / "input.txt").write_text("1\n2\n3\n")
    (root / "params.yaml").write_text(_PARAMS)
    (root / "pyproject.toml").write_text(_PYPROJECT.format(pkg=package))
    (pkg / "__init__.py").write_text("")
    (pkg / "common.py").write_text(textwrap.dedent(_COMMON).lstrip())
    (pkg / "registry.py").write_text(textwrap.dedent(_REGISTRY.format(pkg=package)).lstrip())
    (pkg / "cli.py").write_text(textwrap.dedent(_CLI).lstrip())
    (pkg / "scaling.py").write_text(textwrap.dedent(_SCALING).lstrip())
    for name, body in _STAGES.items():
        header = f"from {package}.common import *  # noqa: F403\nfrom {package}.common import misbehave\n"
        (pkg / f"{name}.py").write_text(header + textwrap.dedent(body)
        )
    return root
