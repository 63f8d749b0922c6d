"""Config: conf/ composes into the committed params.yaml, and every stage refuses unknown keys."""

from __future__ import annotations

import importlib

import pytest
import yaml

from demogate.errors import InputError
from demogate.stage import load_params
from tests.helpers import ROOT, STAGE_ORDER, run, run_stage



def test_composing_conf_reproduces_committed_params(tmp_path):
    out = tmp_path / "params.yaml"
    from dvc.utils.hydra import compose_and_dump

    compose_and_dump(out, str(ROOT / "conf"), None, "config", str(ROOT), [])
    assert yaml.safe_load(out.read_text()) == yaml.safe_load((ROOT / "params.yaml").read_text()), (
        "params.yaml is stale: run `python scripts/compose_params.py`")


def test_robot_override_selects_ur5e(tmp_path):
    out = tmp_path / "params.yaml"
    from dvc.utils.hydra import compose_and_dump

    compose_and_dump(out, str(ROOT / "conf"), None, "config", str(ROOT), ["robot=ur5e", "experiment=tiny"])
    params = yaml.safe_load(out.read_text())
    assert params["robot"]["name"] == "ur5e" and params["robot"]["dof"] == 6
    assert params["train"]["steps"] == 2


def _params_models():
    for name in STAGE_ORDER:
        module = importlib.import_module(f"stages.{name}")
        models = [v for k, v in vars(module).items() if k.endswith("Params") and isinstance(v, type)
                  and v.__module__ == module.__name__]
        for model in models:
            yield name, model


@pytest.mark.parametrize("stage,model", list(_params_models()), ids=lambda x: getattr(x, "__name__", x))
def test_every_stage_refuses_a_mistyped_key(stage, model, tmp_path):
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    section = next(iter(model.model_fields))
    params[section]["mistyped_key"] = 1
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError) as err:
        load_params(model, path)
    assert f"{section}.mistyped_key" in str(err.value) and "params.yaml" in str(err.value)


def test_unknown_key_exits_nonzero_naming_the_key(tmp_path):
    from tests.helpers import copy_project

    project = copy_project(tmp_path / "p")
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["capture"]["episodes_per_cel"] = 3
    (project / "params.yaml").write_text(yaml.safe_dump(params))
    proc = run_stage(project, "capture_sim", check=False)
    assert proc.returncode == 2
    assert "params.yaml: capture.episodes_per_cel" in proc.stderr
    assert not (project / "data").exists()


def test_missing_input_exits_nonzero_naming_the_file(tmp_path):
    from tests.helpers import copy_project

    project = copy_project(tmp_path / "p")
    proc = run_stage(project, "ingest", check=False)
    assert proc.returncode == 2
    assert "data/capture/session.json: file not found" in proc.stderr
    assert run(["ls"], project).stdout.split().count("data") == 0


def test_bad_params_leave_existing_artifacts_untouched(project_copy):
    from tests.helpers import snapshot

    params = yaml.safe_load((project_copy / "params.yaml").read_text())
    params["align"]["streams"]["joint_state"]["max_age"] = 40.0  # mistyped max_age_ms
    (project_copy / "params.yaml").write_text(yaml.safe_dump(params))
    before = snapshot([project_copy / "data/aligned", project_copy / "summaries/align.json"])
    proc = run_stage(project_copy, "align", check=False)
    assert proc.returncode == 2 and "align.streams.joint_state.max_age" in proc.stderr
    assert snapshot([project_copy / "data/aligned", project_copy / "summaries/align.json"]) == before


def test_missing_input_leaves_existing_artifacts_untouched(project_copy):
    from tests.helpers import snapshot

    (project_copy / "data/calibration/registry.json").unlink()
    before = snapshot([project_copy / "data/aligned"])
    proc = run_stage(project_copy, "align", check=False)
    assert proc.returncode == 2 and "data/calibration/registry.json: file not found" in proc.stderr
    assert snapshot([project_copy / "data/aligned"]) == before
