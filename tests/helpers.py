"""Shared helpers of the test suite: a project copy, stage runs, tiny params."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT_FILES = ("stages", "schemas", "demogate", "conf", "scripts", "dvc.yaml", "params.yaml", "pyproject.toml",
                 "requirements.lock", ".dvcignore", ".python-version")
STAGE_ORDER = ("capture_sim", "ingest", "calibrate", "align", "gate_a", "gate_b", "gate_c", "gate_d", "split",
               "convert", "gate_e", "train", "evaluate", "report")


def stage_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env["HF_HUB_OFFLINE"] = "1"
    env["PYTHONPATH"] = ""  # the copy's own packages, never the checkout's
    # DVC runs stage commands with the `python` on PATH: it must be this environment's.
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("DVC_SITE_CACHE_DIR", str(Path(tempfile.gettempdir()) / "demogate-dvc-site-cache"))
    env.setdefault("DVC_NO_ANALYTICS", "1")
    return env


def copy_project(dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in PROJECT_FILES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        elif src.exists():
            shutil.copy2(src, dest / name)
    return dest


def compose_params(project: Path, overrides: list[str]) -> None:
    run([sys.executable, "scripts/compose_params.py", *overrides], project)


def run(cmd: list[str], cwd: Path, check: bool = True, timeout: int = 1800) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=stage_env(), capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc


def run_stage(project: Path, name: str, check: bool = True) -> subprocess.CompletedProcess:
    return run([sys.executable, "-m", f"stages.{name}"], project, check=check)


def snapshot(paths: list[Path]) -> dict[str, bytes]:
    """Every file's bytes under ``paths``: to prove a failing stage touched nothing."""
    out = {}
    for base in paths:
        files = [base] if base.is_file() else sorted(p for p in base.rglob("*") if p.is_file())
        for f in files:
            out[str(f)] = f.read_bytes()
    return out


def edited_params(tmp_path: Path, edit) -> Path:
    """The committed params.yaml with one edit, written into ``tmp_path``: what load_params reads."""
    import yaml

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    edit(params)
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path
