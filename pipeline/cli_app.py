"""The click application behind `pipeline` (entry point: pipeline/cli.py:main).

The engine modules are imported inside the commands. A project adds its own
commands by listing them in ``[tool.pipeline] commands = ["module:attribute"]``
(as Kedro registers CLI plugins); they are imported only when invoked, so that no
command loads numpy, torch, pandas or pyarrow unless it needs them. A registered
command finds the project root with ``ctx.obj["find_root"]()`` and holds the run
lock with ``with ctx.obj["run_lock"]():`` while it changes an output.
"""
from __future__ import annotations

import sys
from contextlib import AbstractContextManager
from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    from pipeline.project import Project

from pipeline.actions import EXIT_STALE_OR_FAILED, EXIT_USAGE, do_run, do_status, fail
from pipeline.executor import MAX_WORKERS
from pipeline.logs import setup_logging


def command_name(ref: str) -> str:
    """The CLI name of a registered command: its attribute with ``_`` as ``-`` (click's own rule)."""
    return ref.partition(":")[2].replace("_", "-")


#: Entry-point group of the commands an installed distribution adds to `pipeline`
#: wherever it is installed (``name = "module:attribute"``): what `pipeline` offers
#: outside any project, where no ``[tool.pipeline] commands`` table can be read.
COMMAND_GROUP = "pipeline.commands"


def registered_commands(project: Path | None) -> dict[str, str]:
    """name -> "module:attribute" of the commands the project registers in
    ``[tool.pipeline] commands``; outside a project (none found upwards and no
    ``--project``), the installed :data:`COMMAND_GROUP` entry points. Empty when the
    project's table is bad (the engine's own commands still work and report the problem)."""
    from pipeline.errors import PipelineError
    from pipeline.project import engine_config, find_root

    try:
        root = find_root() if project is None else project.resolve()
    except PipelineError:
        return installed_commands()
    try:
        config = engine_config(root)
    except (PipelineError, OSError):
        return {}
    return {command_name(ref): ref for ref in config.get("commands", [])}


def installed_commands() -> dict[str, str]:
    """name -> "module:attribute" of the installed :data:`COMMAND_GROUP` entry points."""
    from importlib import metadata

    return {ep.name: ep.value for ep in metadata.entry_points(group=COMMAND_GROUP)}


class PluginGroup(click.Group):
    """The engine's commands plus the project's registered ones (outside a project, the
    installed ones), imported only when invoked (or when ``--help`` lists them), with
    the project root first on sys.path."""

    def _plugins(self, ctx: click.Context) -> dict[str, str]:
        project = ctx.params.get("project")
        return registered_commands(Path(project) if project is not None else None)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._plugins(ctx)))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.commands:
            return self.commands[cmd_name]
        ref = self._plugins(ctx).get(cmd_name)
        return None if ref is None else load_command(cmd_name, ref, ctx.params.get("project"))


def load_command(name: str, ref: str, project: Path | None) -> click.Command:
    """Import a registered command; a command whose module cannot be imported says why when used.

    Inside a project it is imported with the project root first on sys.path (the
    project's copy wins); outside one, from the installed packages."""
    from pipeline.errors import PipelineError
    from pipeline.project import find_root, import_installed, import_ref

    what = f"command {name!r} ([tool.pipeline] commands)"
    try:
        try:
            root = find_root() if project is None else Path(project).resolve()
        except PipelineError:
            command = import_installed(ref, f"command {name!r} (entry point group {COMMAND_GROUP!r})")
        else:
            command = import_ref(ref, root, what)
    except PipelineError as exc:
        return _unavailable(name, str(exc), "A command registered by the project.")
    if not isinstance(command, click.Command):
        return _unavailable(name, f"{ref} is not a click command", "A command registered by the project.")
    return command


def _unavailable(name: str, why: str, help_text: str) -> click.Command:
    @click.command(name=name, help=f"{help_text} (not available: {why})",
                   context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
    def command() -> None:
        raise click.ClickException(f"command {name!r} is not available: {why}")

    return command


def _load(ctx: click.Context, overrides: tuple[str, ...] = (), use_parse_cache: bool = False) -> Project:
    from pipeline.project import load_project

    return load_project(ctx.obj["project"], overrides, use_parse_cache=use_parse_cache)


def _fail(exc: Exception) -> None:
    sys.exit(fail(exc))


_override_option = click.option(
    "-P", "--param", "overrides", multiple=True, metavar="KEY=VALUE",
    help="Override a params.yaml key (YAML value), e.g. -P deepwalk.dim=32. Repeatable.",
)


def _engine_version() -> str:
    from importlib import metadata

    dists = metadata.packages_distributions().get("pipeline") or []
    for dist in dists:
        try:
            return f"{dist} {metadata.version(dist)}"
        except metadata.PackageNotFoundError:
            continue
    return "unknown (not installed as a distribution)"


def _print_version(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    if value and not ctx.resilient_parsing:
        click.echo(f"pipeline, from {_engine_version()}")
        ctx.exit()


@click.group(cls=PluginGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--version", is_flag=True, expose_value=False, is_eager=True, callback=_print_version,
              help="Print the version and exit.")
@click.option("--project", "project", type=click.Path(file_okay=False, path_type=Path), default=None, is_eager=True,
              help="Project root (default: the nearest folder upwards with params.yaml and pyproject.toml).")
@click.option("-v", "--verbose", count=True, help="More logging (repeatable).")
@click.option("-q", "--quiet", count=True, help="Less logging (repeatable); -q also hides the timing table.")
@click.pass_context
def cli(ctx: click.Context, project: Path | None, verbose: int, quiet: int) -> None:
    """Staged, cached, reproducible pipelines: run the stale stages of the project,
    say why a stage is stale, and keep every output whole."""
    from pipeline.project import find_root

    def root() -> Path:
        return find_root() if project is None else project.resolve()

    def run_lock(wait: bool = True) -> AbstractContextManager[None]:
        from pipeline.engine import root_lock

        return root_lock(root(), wait, what=f"`pipeline {ctx.invoked_subcommand}`")

    ctx.ensure_object(dict)
    # What a registered command may use: the project root, and the run lock to hold
    # while it changes an output (so that no run swaps it away meanwhile).
    ctx.obj.update(project=project, verbose=verbose, quiet=quiet, find_root=root, run_lock=run_lock)
    setup_logging(verbose, quiet)


@cli.command()
@click.argument("stages", nargs=-1)
@_override_option
@click.option("--downstream", is_flag=True, help="Also run the stages that depend on the named ones.")
@click.option("--force", "-f", is_flag=True, help="Rerun the named stages (all with `all`) even if fresh.")
@click.option("--dry-run", "-n", is_flag=True, help="Print what would run and why; change nothing.")
@click.option("--no-upstream", is_flag=True, help="Do not run stale upstream stages of the named ones.")
@click.option("--wait", is_flag=True, help="If another run holds the project, wait for it instead of failing.")
@click.option("--executor", type=click.Choice(["local", "ray"]), default=None,
              help="Where the stages' per-scene work runs: local (this machine, the default) or ray (a Ray "
                   "cluster). Default: $PIPELINE_EXECUTOR or local. Never changes an output.")
@click.option("--address", default=None, metavar="HOST:PORT",
              help="The Ray cluster's head (implies --executor ray). Default: $PIPELINE_RAY_ADDRESS, or a Ray "
                   "instance started on this machine for the run.")
@click.option("--workers", type=click.IntRange(1, MAX_WORKERS), default=None, metavar="N",
              help="Threads or processes of the local executor. Default: $PIPELINE_WORKERS, or the CPUs this "
                   "process may use. Never changes an output, so never makes a stage stale.")
@click.pass_context
def run(ctx: click.Context, stages: tuple[str, ...], overrides: tuple[str, ...], downstream: bool, force: bool,
        dry_run: bool, no_upstream: bool, wait: bool, executor: str | None, address: str | None,
        workers: int | None) -> None:
    """Run STAGES (default: all) that are stale, in DAG order, with their stale upstream.

    A failed stage skips only the stages below it. Exit status: 0 success, 1 a stage
    failed, 2 bad usage or project, 3 another run holds the project, 130 interrupted.
    """
    from pipeline.engine import RunOptions

    options = RunOptions(targets=tuple(stages), downstream=downstream, force=force, dry_run=dry_run,
                         upstream=not no_upstream, wait=wait, executor=executor, address=address, workers=workers)
    sys.exit(do_run(ctx.obj["project"], options, overrides, quiet=ctx.obj["quiet"]))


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
@click.option("--check", is_flag=True,
              help="Do not write; exit 1 if dvc.yaml or its code folders differ from the registry.")
@click.pass_context
def dvc(ctx: click.Context, check: bool) -> None:
    """Write dvc.yaml from the stage list (the same DAG for `dvc repro`) and the code
    folders it names (.dvc-code/<stage>/: a link to each code file of the stage)."""
    from pipeline.dvcgen import CODE_DIR, code_links_drift, render_dvc_yaml, write_code_links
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
    folders = project.root / CODE_DIR
    if check:
        drift = code_links_drift(project)
        if current != text:
            click.echo(f"{path} is out of date: run `pipeline dvc`", err=True)
        if drift:
            click.echo(f"{folders} is out of date ({len(drift)} links, e.g. {drift[0]}): run `pipeline dvc`", err=True)
        if current != text or drift:
            sys.exit(EXIT_STALE_OR_FAILED)
        click.echo(f"{path} is up to date")
        return
    if current == text:
        click.echo(f"{path} is up to date")
    else:
        write_text_atomic(path, text)
        click.echo(f"wrote {path}")
    try:
        changed = write_code_links(project)
    except OSError as exc:
        click.echo(f"error: cannot write {folders}: {exc.strerror or exc}", err=True)
        sys.exit(EXIT_STALE_OR_FAILED)
    if changed:
        click.echo(f"wrote {changed} links in {folders}")


TEMPLATE_GROUP = "pipeline.templates"


@cli.command()
@click.argument("folder", type=click.Path(file_okay=False, path_type=Path), default=".")
@click.option("--template", "name", default=None, help="Which installed project template (default: the only one).")
@click.option("--force", is_flag=True, help="Overwrite files that exist.")
def init(folder: Path, name: str | None, force: bool) -> None:
    """Start a project in FOLDER from an installed template: its commented params.yaml,
    a pyproject.toml naming the stages, and whatever else it ships.

    Templates are what installed distributions register under the entry-point group
    ``pipeline.templates`` (a callable returning {relative path: text}).
    """
    from importlib import metadata

    templates = {ep.name: ep for ep in metadata.entry_points(group=TEMPLATE_GROUP)}
    if not templates:
        raise click.ClickException(f"no project template is installed (entry-point group {TEMPLATE_GROUP!r})")
    if name is None:
        if len(templates) > 1:
            raise click.UsageError(f"several templates are installed ({', '.join(sorted(templates))}): pass --template")
        name = next(iter(templates))
    if name not in templates:
        raise click.UsageError(f"no template {name!r}; installed: {', '.join(sorted(templates))}")
    files = templates[name].load()()
    existing = [rel for rel in files if (folder / rel).exists()]
    if existing and not force:
        raise click.ClickException(f"{folder} already has {', '.join(existing)} (pass --force to overwrite)")
    for rel, text in files.items():
        path = folder / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        click.echo(f"wrote {path}")
    click.echo(f"project ready: `pipeline --project {folder} run all` (or run it from inside {folder})")


def run_click(args: list[str]) -> int:
    """Run the click app on ``args``; the exit status."""
    from pipeline.actions import EXIT_INTERRUPTED
    from pipeline.errors import is_user_error

    try:
        code = cli.main(args=args, prog_name="pipeline", standalone_mode=False)
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except Exception as exc:
        if not is_user_error(exc):
            raise
        click.echo(f"error: {exc}", err=True)
        return EXIT_USAGE
    except (click.Abort, KeyboardInterrupt):  # outside a stage (the engine handles it inside one)
        click.echo("interrupted", err=True)
        return EXIT_INTERRUPTED
    return code if isinstance(code, int) else 0
