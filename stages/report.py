"""report: the human-readable release report (Markdown and HTML), one per release.

It prints the dataset version and lineage, the pinned versions of the stack, the
calibration epochs and probes, every gate's checks and per-episode verdicts with
reasons, the split manifests and the training/evaluation figures.
"""

from __future__ import annotations

import html
import importlib.metadata
import json
from pathlib import Path

from demogate.corruption_table import DETECTIONS
from demogate.io import read_model, write_json
from demogate.stage import atomic_outputs, load_params, read_not_applicable, run_stage
from schemas.calibration import CalibrationRegistry
from schemas.common import NOT_APPLICABLE_FILE, StageNotApplicable, StrictModel
from schemas.gates import GateReport
from schemas.metrics import EvalMetrics, TrainMetrics
from schemas.release import ReleaseLineage, ReleaseManifest
from schemas.split import Coverage, SplitManifest

RELEASE = Path("data/release/manifest.json")
LINEAGE = Path("data/release_lineage.json")
REGISTRY = Path("data/calibration/registry.json")
GATES = [Path(f"reports/gates/gate_{g}.json") for g in "abcde"]
SPLITS = Path("data/splits")
COVERAGE = Path("reports/coverage.json")
TRAIN = Path("metrics/train.json")
EVAL = Path("metrics/evaluate.json")
OUT = Path("reports/release")
SUMMARY = Path("summaries/report.json")

PINNED = ("lerobot", "torch", "mujoco", "mink", "pycolmap", "opencv-python-headless", "av", "dvc", "hydra-core",
          "pydantic", "pyarrow", "numpy")


class ReportConfig(StrictModel):
    title: str


class ReportParams(StrictModel):
    report: ReportConfig


def pinned_versions() -> dict[str, str]:
    return {name: importlib.metadata.version(name) for name in PINNED}


def release_sections(manifest: ReleaseManifest, lineage: ReleaseLineage) -> list:
    return [("Dataset version", [
        ["field", "value"], ["version", manifest.version], ["parent version", str(manifest.parent_version)],
        ["repo id", manifest.repo_id], ["robot", manifest.robot], ["task card", manifest.task_card["card_version"]],
        ["episodes", str(len(manifest.episodes))], ["frames", str(sum(e.n_frames for e in manifest.episodes))],
        ["fps", str(manifest.fps)], ["code commit", lineage.code_commit + (" (dirty)" if lineage.code_dirty else "")],
        ["lock file sha256", manifest.lock_file_sha256[:16]], ["params hash", manifest.params_hash[:16]],
        ["recorder", ", ".join(manifest.recorder_versions)]])]


def stream_health_section(manifest: ReleaseManifest) -> tuple:
    def ms(value):
        return "unknown" if value is None else f"{value * 1e3:.2f}"

    return ("Stream health", [["stream", "age p50 max (ms)", "age max (ms)", "missing frames", "stale frames",
                               "clock uncertainty max (ms)"]] +
            [[s, f"{h['age_p50_s_max'] * 1e3:.1f}", f"{h['age_max_s'] * 1e3:.1f}", str(int(h["missing_frames"])),
              str(int(h["stale_frames"])), ms(h["offset_uncertainty_s_max"])]
             for s, h in manifest.stream_health.items()])


def not_applicable_section(skipped: list[StageNotApplicable], gates: list[GateReport]) -> tuple:
    """What no stage could do with this source, and why: reported, never faked."""
    rows = [["stage or gate", "item", "reason"]]
    rows += [[f"gate {g.gate}", n.item, n.reason] for g in gates for n in g.not_applicable]
    rows += [[s.stage, "(whole stage)", s.reason] for s in skipped]
    return ("Not applicable", rows)


def coverage_section(cover: Coverage) -> tuple[str, list[list[str]]]:
    empty = cover.empty_cells
    return (f"Coverage: {len(empty)} of {len(cover.cells)} cells empty "
            f"({' x '.join(f'{len(cover.values[d])} {d}' for d in cover.dimensions)}; the next collection plan)",
            [[*cover.dimensions, "collected", "admitted"]] +
            [[short_epoch(c.values[d]) if d == "calibration_epoch" else c.values[d] for d in cover.dimensions]
             + [str(c.collected), str(c.admitted)] for c in cover.cells])


def short_epoch(value: str) -> str:
    """An episode's epoch key joins one epoch id per entity (entity@epoch); show the distinct epochs once."""
    return "|".join(sorted({part.split("@", 1)[-1] for part in value.split("|")}))


def build_sections(title: str) -> list[tuple[str, list[list[str]] | str]]:
    """Sections as (heading, table rows with a header row, or text); rendered to both formats."""
    no_release = read_not_applicable(RELEASE.parent)
    registry = read_model(REGISTRY, CalibrationRegistry)
    gates = [read_model(p, GateReport) for p in GATES]
    splits = [read_model(p, SplitManifest) for p in sorted(SPLITS.glob("*.json"))
              if p.name != NOT_APPLICABLE_FILE]
    sections: list[tuple[str, list[list[str]] | str]] = []
    if no_release is None:
        manifest = read_model(RELEASE, ReleaseManifest)
        sections.extend(release_sections(manifest, read_model(LINEAGE, ReleaseLineage)))
    else:
        sections.append(("Dataset version", f"No release was built: {no_release.reason}"))
    sections.append(("Pinned dependency versions", [["package", "version"]] +
                     [[k, v] for k, v in pinned_versions().items()]))
    if no_release is None:
        sections.append(stream_health_section(manifest))
    sections.append(("Calibration epochs", [["epoch", "algorithm", "residual", "views", "first", "last"]] +
                     [[e.epoch_id, f"{e.algorithm} ({e.algorithm_version})",
                       f"{e.residual['rms_px']:.3f} px" if (e.residual or {}).get("rms_px") is not None else "unknown",
                       str(e.validation_poses), str(e.first_episode)[:8], str(e.last_episode)[:8]]
                      for e in registry.epochs]))
    def measured(value, fmt):
        return "board not found" if value is None else format(value, fmt)

    sections.append(("Drift probes (fixture board: scene camera against its extrinsics epoch, wrist camera against "
                     "its hand-eye epoch)",
                     [["capture", "camera", "purpose", "RMS (px)", "camera moved (mm)", "rotated (deg)", "thresholds",
                       "passed"]] +
                     [[p.capture_id, p.camera, p.purpose, measured(p.reprojection_rms_px, ".3f"),
                       measured(p.translation_delta_mm, ".3f"), measured(p.rotation_delta_deg, ".4f"),
                       f"{p.threshold_px} px / {p.threshold_mm} mm / {p.threshold_deg} deg", str(p.passed)]
                      for p in registry.probes]))
    for gate in gates:
        sections.append((f"Gate {gate.gate}: {gate.title}", [["check", "passed", "detail"]] +
                         [[c.name, str(c.passed), c.detail] for c in gate.checks] if gate.checks else
                         "No gate-level check applied to these episodes (see Not applicable); per-episode "
                         "findings are in the verdict table."))
    verdict_rows = [["episode"] + [f"gate {g.gate}" for g in gates] + ["reasons"]]
    for uuid in [e.episode_uuid for e in gates[0].episodes]:
        per_gate = [g.verdict_of(uuid) for g in gates]
        reasons = [f"{g.gate}:{r.code}" for g, v in zip(gates, per_gate) if v for r in v.reasons]
        verdict_rows.append([uuid[:8]] + [v.verdict.value if v else "-" for v in per_gate] + ["; ".join(reasons)])
    sections.append(("Verdicts", verdict_rows))
    sections.append(("Corruption suite: which gate fails each defect class (tests/stages/test_corruption_suite.py)",
                     [["defect", "gate", "verdict", "reason", "injected by"]] +
                     [[d.defect, d.gate, d.verdict.value if d.verdict else "stage error naming the file",
                       d.reason, d.injected_by] for d in DETECTIONS]))
    sections.append(("Splits", [["manifest", "question", "holdout unit", "train", "test", "excluded",
                                 "overlap audit", "query hash"]] +
                     [[s.name, s.question, s.holdout_unit, str(len(s.train)), str(len(s.test)), str(len(s.excluded)),
                       "empty" if s.audit.empty else json.dumps(s.audit.overlaps), s.query_hash[:12]]
                      for s in splits]))
    sections.append(coverage_section(read_model(COVERAGE, Coverage)))
    skipped = [r for r in (read_not_applicable(d) for d in (SPLITS, RELEASE.parent)) if r is not None]
    if skipped or any(g.not_applicable for g in gates):
        sections.append(not_applicable_section(skipped, gates))
    if no_release is not None:
        return sections
    train = read_model(TRAIN, TrainMetrics)
    evaluation = read_model(EVAL, EvalMetrics)
    sections.append(("Training", [["release", "steps", "final loss", "steps/s", "train episodes"],
                                  [train.release_version, str(train.steps), f"{train.final_loss:.4f}",
                                   f"{train.steps_per_s:.2f}", str(train.train_episodes)]]))
    sections.append(("Offline evaluation", [["split", "episodes", "frames", "position L1 (mm)", "rotation L1 (deg)",
                                             "gripper L1"]] +
                     [[m.split, str(m.test_episodes), str(m.frames), f"{m.position_l1_mm:.1f}",
                       f"{m.rotation_l1_deg:.2f}", f"{m.gripper_l1:.3f}"] for m in evaluation.offline.values()]))
    return sections


def to_markdown(title: str, sections) -> str:
    lines = [f"# {title}", ""]
    for heading, body in sections:
        lines += [f"## {heading}", ""]
        if isinstance(body, str):
            lines += [body, ""]
            continue
        lines.append("| " + " | ".join(body[0]) + " |")
        lines.append("|" + "---|" * len(body[0]))
        lines += ["| " + " | ".join(c.replace("|", "/") for c in row) + " |" for row in body[1:]]
        lines.append("")
    return "\n".join(lines)


def to_html(title: str, sections) -> str:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1100px}table{border-collapse:collapse;"
             "margin-bottom:1.5em}td,th{border:1px solid #999;padding:3px 8px;font-size:13px}"
             "th{background:#e8eef5}h2{border-bottom:2px solid #36c;padding-top:.5em}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    for heading, body in sections:
        slug = heading.lower().split(":")[0].replace(" ", "-")
        parts.append(f"<section id='{html.escape(slug)}'><h2>{html.escape(heading)}</h2>")
        if isinstance(body, str):
            parts.append(f"<p>{html.escape(body)}</p>")
        else:
            parts.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in body[0]) + "</tr>")
            for row in body[1:]:
                parts.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>")
            parts.append("</table>")
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts)


def main() -> None:
    params = load_params(ReportParams)
    sections = build_sections(params.report.title)
    version = "none" if read_not_applicable(RELEASE.parent) else read_model(RELEASE, ReleaseManifest).version
    title = f"{params.report.title} — release {version}"
    with atomic_outputs(OUT, SUMMARY) as (out, summary):
        out.mkdir(parents=True)
        (out / "report.md").write_text(to_markdown(title, sections))
        (out / "report.html").write_text(to_html(title, sections))
        write_json(summary, {"sections": len(sections), "release": version})


if __name__ == "__main__":
    run_stage("report", main)
