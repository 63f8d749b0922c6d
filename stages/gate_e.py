"""gate_e, release candidate: the release survives reload, windowing and batching, and traces to raw.

One episode window and one batch go through reload -> temporal window -> batch and
are compared with the aligned source: values, dtypes, shapes, event times, masks,
task and episode boundaries. One sample is traced from the manifest to its raw
objects, whose content hashes must still match. A failure rejects promotion: the
stage exits non-zero and training never sees the release.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from demogate.gatekit import Findings, write_gate
from demogate.io import column_array, read_model, read_table, sha256_file
from demogate.lerobot_io import load_dataset
from demogate.rawstore import object_path
from demogate.stage import atomic_outputs, read_not_applicable, run_stage
from schemas.aligned import AlignedIndex
from schemas.common import Verdict
from schemas.gates import GateReport
from schemas.imported import NotApplicable
from schemas.release import ReleaseManifest
from schemas.release_store import GATE_E_RELEASE_TABLE

RELEASE = Path("data/release")
ALIGNED = Path("data/aligned")
STORE = Path("data/raw_store")
REPORT = Path("reports/gates/gate_e.json")
SUMMARY = Path("summaries/gate_e.json")


def gate_e(release_dir: Path, aligned_dir: Path, store_root: Path):
    manifest_sha256 = sha256_file(release_dir / "manifest.json")
    manifest = read_model(release_dir / "manifest.json", ReleaseManifest)
    findings = Findings(manifest.episode_uuids)
    index = {e.episode_uuid: e for e in read_model(aligned_dir / "index.json", AlignedIndex).episodes}
    fps = manifest.fps
    window = [-2 / fps, -1 / fps, 0.0]
    dataset = load_dataset(release_dir / manifest.dataset_dir, manifest.repo_id,
                           delta_timestamps={"observation.state": window, "action": [0.0, 1 / fps, 2 / fps]})
    lengths = {e.lerobot_index: e.n_frames for e in manifest.episodes}
    stored = {int(i): int(n) for i, n in zip(dataset.meta.episodes["episode_index"], dataset.meta.episodes["length"])}
    findings.check("episode_boundaries", stored == lengths, "episode lengths in metadata equal the manifest",
                   episodes=len(stored))
    episode = manifest.episodes[0]
    source = read_table(aligned_dir / "episodes" / index[episode.episode_uuid].file)
    start = int(dataset.meta.episodes["dataset_from_index"][episode.lerobot_index])
    k = min(5, episode.n_frames - 1)
    item = dataset[start + k]
    expected_state = np.hstack([column_array(source, "joint_state.position")[k - 2:k + 1],
                                column_array(source, "gripper_state.width").reshape(-1, 1)[k - 2:k + 1]]).astype(np.float32)
    window_ok = (item["observation.state"].dtype == torch.float32 and tuple(item["observation.state"].shape)
                 == expected_state.shape and np.allclose(item["observation.state"].numpy(), expected_state, atol=1e-6))
    findings.check("window_values", window_ok, "a 3-frame state window equals the aligned source")
    t_ok = np.isclose(float(item["demogate.t_event"].reshape(-1)[0]), float(column_array(source, "t")[k]), atol=1e-9)
    findings.check("event_time", bool(t_ok), "demogate.t_event survives as the true event time")
    mask = item["demogate.mask_joint_state"].numpy().reshape(-1)
    expected_mask = np.array([column_array(source, f"joint_state.mask.{m}")[k]
                              for m in ("pad", "missing", "repeated", "interpolated", "stale")])
    findings.check("masks", mask.dtype == np.bool_ and np.array_equal(mask, expected_mask),
                   "per-stream masks survive as bool vectors")
    findings.check("task", item["task"] == manifest.task_card["instruction"], "task text comes from the task card")
    pad_item = dataset[start]
    findings.check("window_padding", bool(pad_item["observation.state_is_pad"][:2].all()),
                   "a window before the episode start is marked as padding")
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False)
    batch = next(iter(loader))
    batch_ok = tuple(batch["action"].shape) == (4, 3, len(manifest.features["action"].names or []))
    findings.check("batch_shapes", batch_ok, "a batch keeps (batch, window, dim) shapes", shape=str(tuple(batch["action"].shape)))
    trace_ok = True
    for name, digest in episode.raw_hashes.items():
        path = object_path(store_root, digest)
        if not path.exists() or sha256_file(path) != digest:
            trace_ok = False
            findings.flag(episode.episode_uuid, Verdict.REJECT, "raw_trace_broken", f"{name} not in the raw store")
    findings.check("trace_to_raw", trace_ok, "one sample traces from the manifest to raw objects with matching hashes",
                   files=len(episode.raw_hashes))
    for check in findings.checks:
        if not check.passed:
            for uuid in manifest.episode_uuids:
                findings.flag(uuid, Verdict.REJECT, f"release_{check.name}", check.detail)
    # Names the manifest it checked, so publish can refuse a report about another candidate.
    return findings.report("E", "Release candidate: round trip and lineage", must_pass=True, tables={
        GATE_E_RELEASE_TABLE: [{"version": manifest.version, "manifest_sha256": manifest_sha256}]})


def main() -> None:
    with atomic_outputs(REPORT, SUMMARY) as (report_path, summary):
        upstream = read_not_applicable(RELEASE)
        if upstream is not None:  # no release candidate: nothing to round-trip, and the report says so
            report = GateReport(gate="E", title="Release candidate: not applicable", checks=[], episodes=[],
                                passed=True, not_applicable=[NotApplicable(item="release_round_trip",
                                                                           reason=upstream.reason)])
        else:
            report = gate_e(RELEASE, ALIGNED, STORE)
        write_gate(report, report_path, summary)
    if not report.passed:
        failed = [c.name for c in report.checks if not c.passed]
        print(f"gate_e: promotion rejected, failed checks: {failed}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    run_stage("gate_e", main)
