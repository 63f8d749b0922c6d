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


def _git_dvc_repo(project: Path, overrides: list[str], message: str) -> Path:
    """Compose params, then make the project a git + DVC repository with one commit, as a user's would be."""
    (project / ".gitignore").write_text(".venv/\n__pycache__/\n")
    compose_params(project, overrides)
    run(["git", "init", "-q"], project)
    run(["git", "config", "user.email", "ci@example.invalid"], project)
    run(["git", "config", "user.name", "ci"], project)
    _dvc(project, "init", "-q")
    (project / ".dvc/config").write_text((Path(__file__).resolve().parents[1] / ".dvc/config").read_text())
    run(["git", "add", "-A"], project)
    run(["git", "commit", "-qm", message], project)
    return project


@pytest.fixture(scope="module")
def dag_repo(tmp_path_factory) -> Path:
    return _git_dvc_repo(copy_project(tmp_path_factory.mktemp("dag") / "repo"), ["experiment=tiny"], "tiny project")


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


def test_noop_repro_row_reruns_nothing_upstream_of_an_evaluate_change(dag_repo, tmp_path):
    """benchmarks.run_all's `noop` row on a DVC-run project: a no-op repro runs no stage, and an evaluate-only
    param change would rerun evaluate and report only (read from `dvc repro --dry`)."""
    from tests.test_benchmarks import run_rows

    _, rows = run_rows(dag_repo, tmp_path, ["noop"])
    noop = rows[0]
    assert noop["key"] == "noop" and noop["value"] is not None, noop
    # A dry run cannot know that evaluate's new metrics will change report's inputs, so it lists evaluate alone.
    would_run = set(noop["data"]["would_run"])
    assert noop["data"]["upstream"] == [] and "evaluate" in would_run and would_run <= {"evaluate", "report"}, noop


def test_dvc_exp_run_compares_training_settings_and_reruns_only_downstream(dag_repo):
    """`dvc exp run -S train.<key>=...`: only train, evaluate and report rerun, and `dvc exp show` compares."""
    run(["git", "add", "-A"], dag_repo)
    run(["git", "commit", "-qm", "tiny run"], dag_repo)
    baseline = json.loads((dag_repo / "metrics/train.json").read_text())
    out = _dvc(dag_repo, "exp", "run", "-n", "longer", "-S", "experiment=tiny", "-S", "train.steps=4",
               "-S", "train.lr=0.0003")
    ran = {line.split("'")[1] for line in out.stdout.splitlines() if line.startswith("Running stage")}
    assert ran == {"train", "evaluate", "report"}, out.stdout
    shown = json.loads(_dvc(dag_repo, "exp", "show", "--json").stdout)
    experiments = {}
    for commit in shown:  # the workspace and baseline commits, each with the experiments derived from it
        named = [(commit.get("name") or commit["rev"], commit)]
        named += [(r.get("name") or e.get("name") or e["rev"], e) for r in commit.get("experiments") or []
                  for e in r["revs"]]
        for name, exp in named:
            data = exp.get("data") or {}
            params = data.get("params", {}).get("params.yaml", {}).get("data", {})
            metrics = data.get("metrics", {})
            if params and metrics:
                experiments[name] = (params["train"], metrics)
    assert "longer" in experiments, list(experiments)
    longer_params, longer_metrics = experiments["longer"]
    assert longer_params["steps"] == 4 and longer_params["lr"] == 0.0003
    train_metrics = longer_metrics["metrics/train.json"]["data"]
    assert train_metrics["steps"] == 4 and baseline["steps"] == 2
    assert "split_in_domain" in longer_metrics["metrics/evaluate.json"]["data"]["offline"]
    others = [p for name, (p, _) in experiments.items() if name != "longer"]
    assert any(p["steps"] == 2 for p in others)  # the baseline row sits beside it


def test_dvc_exp_run_on_the_ur5e(dag_repo):
    run(["git", "add", "-A"], dag_repo)
    run(["git", "commit", "-qm", "default run", "--allow-empty"], dag_repo)
    _dvc(dag_repo, "exp", "run", "-S", "robot=ur5e", "-S", "experiment=tiny")
    shown = json.loads(_dvc(dag_repo, "exp", "show", "--json").stdout)
    text = json.dumps(shown)
    assert "ur5e" in text and "position_l1_mm" in text
    manifest = json.loads((dag_repo / "data/release/manifest.json").read_text())
    assert manifest["robot"] == "ur5e"


def test_dvc_repro_from_imported_hdf5_recordings(tmp_path):
    """`source=hdf5`: the DAG starts from seed-001 files instead of capture_sim and reports what cannot apply."""
    from tests.fixtures.make_seed001_hdf5 import write_seed001_episode

    project = copy_project(tmp_path / "repo")
    for i in range(2):
        write_seed001_episode(project / f"data/import/hdf5/episode_{i:03d}.hdf5", n_frames=45, seed=i)
    _git_dvc_repo(project, ["source=hdf5", "source.path=data/import/hdf5"], "imported project")
    _dvc(project, "repro", "report")
    assert not (project / "data/capture").exists()  # capture_sim is not upstream of an imported source
    assert json.loads((project / "summaries/ingest.json").read_text())["episodes"] == 2
    gates = [json.loads((project / f"reports/gates/gate_{g}.json").read_text()) for g in "abcd"]
    assert all(g["not_applicable"] for g in gates)
    assert "No release was built" in (project / "reports/release/report.md").read_text()
    status = _dvc(project, "status", "report").stdout
    assert "up to date" in status or status.strip() == ""
