"""The click application behind `pipeline` (entry point: pipeline/cli.py:main).

The engine modules are imported inside the commands, and the extra command
modules (`kge-eval`, `embeddings`) only when they are invoked, so that no command
loads numpy, torch, pandas or pyarrow unless it needs them.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

import click

from pipeline.actions import EXIT_STALE_OR_FAILED, EXIT_USAGE, do_run, do_status, fail, setup_logging

#: name -> ("module:attribute", one-line help shown without importing the module)
LAZY_COMMANDS: dict[str, tuple[str, str]] = {
    "kge-eval": ("models.kge.cli:kge_eval", "Train and score a KGE model on an OpenKE folder (filtered link prediction)."),
    "embeddings": ("models.store.cli:embeddings", "The versioned embedding store (list, show, similar, export, import)."),
}

class LazyGroup(click.Group):
    """A group whose listed subcommands are imported only when invoked."""

    def __init__(self, *args: Any, lazy_subcommands: dict[str, tuple[str, str]] | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.lazy_subcommands = dict(lazy_subcommands or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy_subcommands))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy_subcommands:
            return self._load(cmd_name)
        return super().get_command(ctx, cmd_name)

    def _load(self, name: str) -> click.Command:
        ref, help_text = self.lazy_subcommands[name]
        module_name, _, attr = ref.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            # Only "the command module itself is absent" means not available; a missing
            # dependency inside it is a real error and propagates.
            if exc.name is None or not module_name.startswith(exc.name):
                raise
            return _unavailable(name, f"{module_name} is not installed in this checkout yet", help_text)
        command = getattr(module, attr, None)
        if not isinstance(command, click.Command):
            return _unavailable(name, f"{ref} is not a click command", help_text)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            if name in self.lazy_subcommands:
                rows.append((name, self.lazy_subcommands[name][1]))
            else:
                cmd = super().get_command(ctx, name)
                if cmd is not None and not cmd.hidden:
                    rows.append((name, cmd.get_short_help_str(limit=formatter.width - 6 - 14)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def _unavailable(name: str, why: str, help_text: str) -> click.Command:
    @click.command(name=name, help=f"{help_text} (not available: {why})",
                   context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
    def command() -> None:
        raise click.ClickException(f"command {name!r} is not available: {why}")

    return command


def _load(ctx: click.Context, overrides: tuple[str, ...] = (), use_parse_cache: bool = False):
    from pipeline.project import load_project

    return load_project(ctx.obj["project"], overrides, use_parse_cache=use_parse_cache)


def _fail(exc: Exception) -> None:
    sys.exit(fail(exc))


_override_option = click.option(
    "-P", "--param", "overrides", multiple=True, metavar="KEY=VALUE",
    help="Override a params.yaml key (YAML value), e.g. -P deepwalk.dim=32. Repeatable.",
)


@click.group(cls=LazyGroup, lazy_subcommands=LAZY_COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--project", "project", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Project root (default: the nearest folder upwards with params.yaml and pyproject.toml).")
@click.option("-v", "--verbose", count=True, help="More logging (repeatable).")
@click.option("-q", "--quiet", count=True, help="Less logging (repeatable); -q also hides the timing table.")
@click.pass_context
def cli(ctx: click.Context, project: Path | None, verbose: int, quiet: int) -> None:
    """Staged, cached, reproducible pipeline: AI2-THOR scenes -> knowledge graph ->
    embeddings -> object-goal navigation."""
    ctx.ensure_object(dict)
    ctx.obj.update(project=project, verbose=verbose, quiet=quiet)
    setup_logging(verbose, quiet)


@cli.command()
@click.argument("stages", nargs=-1)
@_override_option
@click.option("--downstream", is_flag=True, help="Also run the stages that depend on the named ones.")
@click.option("--force", "-f", is_flag=True, help="Rerun the named stages (all with `all`) even if fresh.")
@click.option("--dry-run", "-n", is_flag=True, help="Print what would run and why; change nothing.")
@click.option("--no-upstream", is_flag=True, help="Do not run stale upstream stages of the named ones.")
@click.option("--wait", is_flag=True, help="If another run holds the project, wait for it instead of failing.")
@click.pass_context
def run(ctx: click.Context, stages: tuple[str, ...], overrides: tuple[str, ...], downstream: bool, force: bool,
        dry_run: bool, no_upstream: bool, wait: bool) -> None:
    """Run STAGES (default: all) that are stale, in DAG order, with their stale upstream.

    A failed stage skips only the stages below it. Exit status: 0 success, 1 a stage
    failed, 2 bad usage or project, 3 another run holds the project, 130 interrupted.
    """
    sys.exit(do_run(ctx.obj["project"], stages, overrides, downstream=downstream, force=force, dry_run=dry_run,
                    no_upstream=no_upstream, wait=wait, quiet=ctx.obj["quiet"]))


@cli.command()
@click.argument("stages", nargs=-1)
@_override_option
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.pass_context
def status(ctx: click.Context, stages: tuple[str, ...], overrides: tuple[str, ...], as_json: bool) -> None:
    """Whether each stage is fresh or stale, and why. Exit code 0 when all fresh, 1 otherwise."""
    sys.exit(do_status(ctx.obj["project"], stages, overrides, as_json))


@cli.command()
@click.option("--dot", is_flag=True, help="Graphviz dot instead of text.")
@click.pass_context
def dag(ctx: click.Context, dot: bool) -> None:
    """The stage graph (derived from outs -> deps)."""
    from pipeline.errors import PipelineError

    try:
        project = _load(ctx)
    except PipelineError as exc:
        _fail(exc)
        return
    if dot:
        click.echo("digraph pipeline {")
        click.echo("  rankdir=LR;")
        for name in project.dag.order:
            click.echo(f'  "{name}";')
        for name in project.dag.order:
            for up in project.dag.upstream[name]:
                click.echo(f'  "{up}" -> "{name}";')
        click.echo("}")
        return
    width = max(len(n) for n in project.dag.order) if project.dag.order else 0
    for name in project.dag.order:
        ups = project.dag.upstream[name]
        spec = project.stage(name)
        arrow = ("<- " + ", ".join(ups)) if ups else "(source)"
        click.echo(f"{name:<{width}}  {arrow}")
        if ctx.obj["verbose"] and spec.description:
            click.echo(f"{'':<{width}}    {spec.description}")


@cli.command()
@click.argument("keys", nargs=-1)
@_override_option
@click.pass_context
def params(ctx: click.Context, keys: tuple[str, ...], overrides: tuple[str, ...]) -> None:
    """The effective params (params.yaml with -P overrides), whole or for KEYS."""
    import yaml

    from pipeline.errors import PipelineError
    from pipeline.params import lookup

    try:
        project = _load(ctx, overrides)
    except PipelineError as exc:
        _fail(exc)
        return
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    if not keys:
        click.echo(yaml.dump(project.params, Dumper=dumper, sort_keys=False).rstrip())
        return
    for key in keys:
        try:
            value = lookup(project.params, key)
        except KeyError:
            click.echo(f"error: {project.params_path} has no key {key!r}", err=True)
            sys.exit(EXIT_USAGE)
        click.echo(yaml.dump({key: value}, Dumper=dumper, sort_keys=False).rstrip())


@cli.command()
@click.option("--check", is_flag=True, help="Do not write; exit 1 if dvc.yaml differs from the registry.")
@click.pass_context
def dvc(ctx: click.Context, check: bool) -> None:
    """Write dvc.yaml from the stage registry (the same DAG for `dvc repro`)."""
    from pipeline.dvcgen import render_dvc_yaml
    from pipeline.errors import PipelineError
    from pipeline.lock import write_text_atomic

    try:
        project = _load(ctx)
    except PipelineError as exc:
        _fail(exc)
        return
    text = render_dvc_yaml(project)
    path = project.root / "dvc.yaml"
    current = path.read_text(encoding="utf-8") if path.exists() else None
    if check:
        if current != text:
            click.echo(f"{path} is out of date: run `pipeline dvc`", err=True)
            sys.exit(EXIT_STALE_OR_FAILED)
        click.echo(f"{path} is up to date")
        return
    if current == text:
        click.echo(f"{path} is up to date")
    else:
        write_text_atomic(path, text)
        click.echo(f"wrote {path}")


def run_click(args: list[str]) -> int:
    """Run the click app on ``args``; the exit status."""
    from pipeline.actions import EXIT_INTERRUPTED

    try:
        code = cli.main(args=args, prog_name="pipeline", standalone_mode=False)
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except (click.Abort, KeyboardInterrupt):  # outside a stage (the engine handles it inside one)
        click.echo("interrupted", err=True)
        return EXIT_INTERRUPTED
    return code if isinstance(code, int) else 0
