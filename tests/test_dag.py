"""End to end: the real DVC DAG in a temporary git repository, then the release loads with LeRobotDataset."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.helpers import compose_params, copy_project, run

pytestmark = pytest.mark.slow


def _dvc(project: Path, *args: str, timeout: int = 1800):
    return run([sys.executable, "-m", "dvc", *args], project, timeout=timeout)


@pytest.fixture(scope="module")
def dag_repo(tmp_path_factory) -> Path:
    project = copy_project(tmp_path_factory.mktemp("dag") / "repo")
    (project / ".gitignore").write_text(".venv/\n__pycache__/\n")
    compose_params(project, ["experiment=tiny"])
    run(["git", "init", "-q"], project)
    run(["git", "config", "user.email", "ci@example.invalid"], project)
    run(["git", "config", "user.name", "ci"], project)
    _dvc(project, "init", "-q")
    (project / ".dvc/config").write_text((Path(__file__).resolve().parents[1] / ".dvc/config").read_text())
    run(["git", "add", "-A"], project)
    run(["git", "commit", "-qm", "tiny project"], project)
    return project


def test_dvc_repro_builds_a_loadable_release(dag_repo):
    _dvc(dag_repo, "repro")
    manifest = json.loads((dag_repo / "data/release/manifest.json").read_text())
    from demogate.lerobot_io import load_dataset

    ds = load_dataset(dag_repo / "data/release/dataset", manifest["repo_id"],
                      delta_timestamps={"action": [0.0, 1 / manifest["fps"]]})
    assert ds.num_episodes == len(manifest["episodes"]) >= 2
    assert "action_is_pad" in ds[0]
    lineage = json.loads((dag_repo / "data/release_lineage.json").read_text())
    assert len(lineage["code_commit"]) == 40
    status = _dvc(dag_repo, "status").stdout
    assert "up to date" in status or status.strip() == ""
    evaluate = json.loads((dag_repo / "metrics/evaluate.json").read_text())
    assert evaluate["offline"]["split_in_domain"]["position_l1_mm"] > 0


def test_dvc_exp_run_on_the_ur5e(dag_repo):
    run(["git", "add", "-A"], dag_repo)
    run(["git", "commit", "-qm", "default run", "--allow-empty"], dag_repo)
    _dvc(dag_repo, "exp", "run", "-S", "robot=ur5e", "-S", "experiment=tiny")
    shown = json.loads(_dvc(dag_repo, "exp", "show", "--json").stdout)
    text = json.dumps(shown)
    assert "ur5e" in text and "position_l1_mm" in text
    manifest = json.loads((dag_repo / "data/release/manifest.json").read_text())
    assert manifest["robot"] == "ur5e"
