"""The run's worker count is a machine setting, not a param: ``pipeline run --workers N``
or ``PIPELINE_WORKERS`` reaches ``ctx.map`` without the stage passing it, is recorded
nowhere, and changing it leaves every stage fresh and every output byte-identical."""
from __future__ import annotations

import textwrap
from pathlib import Path

from tests.support.engine import clean_env, pipeline_process

MAPPED = '''
from tests.support.mapped import scaled


def run(ctx):
    values = ctx.map(scaled, range(12), shared={"factor": ctx.param("factor")})
    ctx.log.warning("mapped on %d workers", ctx.workers)
    ctx.out("data/values.txt").write_text(" ".join(map(str, values)) + "\\n")
'''
TOTAL = '''
def run(ctx):
    values = ctx.dep("data/values.txt").read_text().split()
    ctx.out("total.txt").write_text(str(sum(int(v) for v in values)) + "\\n")
'''


def _project(root: Path) -> Path:
    pkg = root / "wstages"
    pkg.mkdir(parents=True)
    (root / "params.yaml").write_text("factor: 3\n")
    (root / "pyproject.toml").write_text('[tool.pipeline]\nstages = "wstages.registry:STAGES"\n'
                                         'packages = ["wstages"]\n')
    (pkg / "__init__.py").write_text("")
    (pkg / "registry.py").write_text(textwrap.dedent('''
        from pipeline.stage import StageSpec

        STAGES = [
            StageSpec(name="mapped", entry="wstages.mapped:run", outs=("data/values.txt",), params=("factor",)),
            StageSpec(name="total", entry="wstages.total:run", deps=("data/values.txt",), outs=("total.txt",)),
        ]
    '''))
    (pkg / "mapped.py").write_text(MAPPED)
    (pkg / "total.py").write_text(TOTAL)
    return root


def _snapshot(root: Path) -> dict[str, bytes]:
    return {name: (root / name).read_bytes() for name in ("data/values.txt", "total.txt", "pipeline.lock")}


def test_changing_the_worker_count_reruns_nothing_and_changes_no_byte(tmp_path: Path):
    project = _project(tmp_path / "p")
    first = pipeline_process(project, "run", "--workers", "1")
    assert first.returncode == 0, first.stderr
    assert "mapped on 1 workers" in first.stderr
    before = _snapshot(project)
    assert before["data/values.txt"] == b" ".join(str(3 * i).encode() for i in range(12)) + b"\n"
    for args, env in ((("--workers", "3"), {}), ((), {"PIPELINE_WORKERS": "2"})):
        status = pipeline_process(project, "status", env=clean_env(**env))
        assert status.returncode == 0 and "would run" not in status.stdout, status.stdout + status.stderr
        again = pipeline_process(project, "run", *args, env=clean_env(**env))
        assert again.returncode == 0 and "mapped on" not in again.stderr  # nothing ran
        assert _snapshot(project) == before
    forced = pipeline_process(project, "run", "--force", "--workers", "3")
    assert forced.returncode == 0 and "mapped on 3 workers" in forced.stderr, forced.stderr
    assert _snapshot(project) == before  # the same bytes, and the same lock: the count is recorded nowhere
    from_env = pipeline_process(project, "run", "--force", env=clean_env(PIPELINE_WORKERS="2"))
    assert "mapped on 2 workers" in from_env.stderr and _snapshot(project) == before


def test_a_bad_worker_count_fails_before_any_stage_naming_what_set_it(tmp_path: Path):
    project = _project(tmp_path / "p")
    bad_env = pipeline_process(project, "run", env=clean_env(PIPELINE_WORKERS="many"))
    assert bad_env.returncode == 2 and "PIPELINE_WORKERS: 'many' is not a number of workers" in bad_env.stderr
    bad_option = pipeline_process(project, "run", "--workers", "0")
    assert bad_option.returncode == 2 and "--workers" in bad_option.stderr
    assert not (project / "pipeline.lock").exists() and "Traceback" not in bad_env.stderr + bad_option.stderr
