"""The benchmark runner: every row of its table gets a measured value or says why it has none."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.run_all import ROWS, Row, downstream_of, markdown, render_encode_seconds

ROOT = Path(__file__).resolve().parents[1]


def test_downstream_of_evaluate_is_read_from_dvc_yaml():
    assert downstream_of("evaluate") == {"evaluate", "report"}
    assert {"align", "gate_a", "convert", "train", "evaluate", "report"} <= downstream_of("calibrate")
    assert "ingest" not in downstream_of("calibrate")


def test_render_encode_seconds_reads_the_stage_spans(tmp_path):
    (tmp_path / "capture_sim.json").write_text(json.dumps(
        {"episodes": 2, "timings": {"total_s": 10.0, "simulate_render_s": 6.0, "video_encode_s": 2.5}}))
    (tmp_path / "ingest.json").write_text(json.dumps({"episodes": 2}))
    assert render_encode_seconds(tmp_path) == {
        "capture_sim": {"simulate_render_s": 6.0, "video_encode_s": 2.5, "total_s": 10.0}}


def test_a_row_without_a_value_shows_its_reason():
    table = markdown([Row("audit", "audit vs fastest peer", None, ">= 3x", None, "cmd",
                          reason="peers not installed: bash setup.sh")])
    assert "not measured: peers not installed: bash setup.sh" in table and "| n/a |" in table


def run_rows(project: Path, work: Path, rows: list[str]) -> tuple[subprocess.CompletedProcess, list[dict]]:
    out = work / "table.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL="egl", HF_HUB_OFFLINE="1")
    proc = subprocess.run([sys.executable, "-m", "benchmarks.run_all", "--project", str(project), "--quick",
                           "--repro-config", "tiny", "--work", str(work / "work"), "--json", str(out),
                           "--only", *rows], cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stderr[-5000:]
    return proc, json.loads(out.read_text())["rows"]


@pytest.mark.slow
def test_quick_run_fills_the_measured_rows(tiny_project, tmp_path):
    """Every row but the two that need a DVC-run project (test_dag.py runs `noop` on one; `repro_share` is a
    whole extra `dvc repro`, run by hand)."""
    proc, rows = run_rows(tiny_project, tmp_path, ["align", "audit", "convert", "memory", "scale_out"])
    assert sorted(r["key"] for r in rows) == ["align", "audit", "convert", "memory", "scale_out"] and len(ROWS) == 7
    for r in rows:
        assert r["command"], r
        if r["value"] is None:  # only a stated reason may stand in for a figure, never a failure
            assert r["reason"] and not r["reason"].startswith("failed"), r
        else:
            assert r["met"] in (True, False), r
    assert "| figure | value | target | met? | command |" in proc.stdout


HOG = """
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from demogate.executor import ExecutorConfig, map_tasks

def hog(mib):
    block = np.ones(mib * 2**20, np.uint8)
    return int(block.sum())

if __name__ == "__main__":
    map_tasks(hog, [(300,), (300,)], ExecutorConfig(kind="process", workers=2))
"""


def test_tree_memory_counts_the_executor_workers(tmp_path):
    """convert's heavy work runs in forkserver workers, which are not the run's own children, so wait4 on the
    run never reports them (and its ru_maxrss starts from the forking parent's RSS); the /proc sampler sees
    the 300 MiB each worker held."""
    from benchmarks.convert_throughput import TreeMemory

    script = tmp_path / "hog.py"
    script.write_text(HOG)
    proc = subprocess.Popen([sys.executable, str(script), str(ROOT)])
    memory = TreeMemory(proc.pid, interval_s=0.01)
    _, status, _ = os.wait4(proc.pid, 0)
    memory.stop()
    assert os.waitstatus_to_exitcode(status) == 0
    assert memory.hwm_kib[proc.pid] / 1024 < 250  # the run itself never held the blocks
    worker_peaks = sorted(memory.hwm_kib.values())[-2:]
    assert all(peak / 1024 > 300 for peak in worker_peaks), memory.hwm_kib
    assert memory.peak_total_kib / 1024 > 300
