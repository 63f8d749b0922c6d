from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["HF_HUB_OFFLINE"] = "1"

from demogate.stage import force_rmtree  # noqa: E402
from tests.helpers import STAGE_ORDER, compose_params, copy_project, run_stage  # noqa: E402


@pytest.fixture(scope="session")
def tiny_project(tmp_path_factory) -> Path:
    """The whole pipeline run once, stage by stage, on the tiny experiment; tests read its outputs."""
    project = copy_project(tmp_path_factory.mktemp("tiny") / "project")
    compose_params(project, ["experiment=tiny"])
    for name in STAGE_ORDER:
        run_stage(project, name)
    return project


@pytest.fixture
def project_copy(tiny_project, tmp_path) -> Iterator[Path]:
    """A private copy of the finished tiny run, for tests that corrupt inputs.

    Each copy is about 240 MB and some 80 tests take one, so the copy is removed when its test
    ends (pass or fail); keeping them all would ask CI for about 20 GB of scratch disk.
    """
    dest = tmp_path / "project"
    shutil.copytree(tiny_project, dest, symlinks=True)
    for p in dest.rglob("*"):
        if p.is_file():
            p.chmod(0o644 if not str(p).startswith(str(dest / "data" / "raw_store")) else 0o444)
    yield dest
    force_rmtree(dest)
