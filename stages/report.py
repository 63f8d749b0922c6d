"""report: the human-readable release report (Markdown and HTML), one per release.

It prints the dataset version and lineage, the pinned versions of the stack, the
calibration epochs and probes with a drift plot per camera, every gate's checks and
per-episode verdicts with reasons, one timeline figure per aligned episode (released or
not), the split manifests and coverage, and the training/evaluation figures. Figures are
PNG files under ``reports/release/figures/`` (linked from the Markdown) and inline
``data:`` images in the HTML, so the HTML file stands alone.
"""

from __future__ import annotations

import base64
import html
import importlib.metadata
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pydantic import Field

from demogate import report_plots
from demogate.corruption_table import DETECTIONS
from demogate.io import read_model, read_table, write_json
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, progress, read_not_applicable, run_stage
from schemas.aligned import AlignedIndex
from schemas.calibration import CalibrationRegistry
from schemas.common import NOT_APPLICABLE_FILE, VERDICT_ORDER, StageNotApplicable, StrictModel, TaskFailure
from schemas.gates import GateReport
from schemas.metrics import EvalMetrics, TrainMetrics
from schemas.release import ReleaseLineage, ReleaseManifest
from schemas.split import Coverage, SplitManifest

RAW_STORE = Path("data/raw_store")
ALIGNED = Path("data/aligned")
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
FIGURES = "figures"  # under OUT

PINNED = ("lerobot", "torch", "mujoco", "mink", "pycolmap", "opencv-python-headless", "av", "dvc", "hydra-core",
          "pydantic", "pyarrow", "numpy")


class ReportConfig(StrictModel):
    title: str
    timeline_episodes: int | Literal["all"] = Field(
        "all", description="how many episode timelines to draw: non-pass and released episodes first, then the "
                           "rest, in aligned order; 'all' draws every aligned episode")


@dataclass(frozen=True)
class ReportFigure:
    caption: str
    file: str = field(metadata={"doc": "path under reports/release, linked from the Markdown"})
    png: bytes


@dataclass(frozen=True)
class MarkedTable:
    """A table some of whose rows must stand out (e.g. empty coverage cells: the next collection plan)."""

    rows: list[list[str]]
    marked: frozenset[int] = field(metadata={"doc": "indices into rows (0 is the header, never marked)"})
    legend: str


class ReportParams(StrictModel):
    report: ReportConfig


def pinned_versions() -> dict[str, str]:
    return {name: importlib.metadata.version(name) for name in PINNED}


def release_sections(manifest: ReleaseManifest, lineage: ReleaseLineage) -> list:
    code = manifest.code
    return [("Dataset version", [
        ["field", "value"], ["version", manifest.version], ["parent version", str(manifest.parent_version)],
        ["repo id", manifest.repo_id], ["robot", manifest.robot], ["task card", manifest.task_card["card_version"]],
        ["episodes", str(len(manifest.episodes))], ["frames", str(sum(e.n_frames for e in manifest.episodes))],
        ["fps", str(manifest.fps)], ["code commit", lineage.code_commit + (" (dirty)" if lineage.code_dirty else "")],
        ["source sha256", code.source_sha256[:16]],
        ["lock file sha256", (code.lock_file_sha256 or f"unknown: {code.lock_file_unknown_reason}")[:16]],
        ["params hash", manifest.params_hash[:16]], ["lerobot", code.lerobot_version],
        ["recorder", ", ".join(f"{r.recorder_version} (sha256 {r.recorder_sha256[:12]}, {r.episodes} episodes)"
                               for r in code.recorders)]])]


def _ms(value: float | None) -> str:
    return "unknown" if value is None else f"{value * 1e3:.2f}"


def _num(value: float | None, fmt: str = ".3f") -> str:
    return "unknown" if value is None else format(value, fmt)


def stream_health_section(manifest: ReleaseManifest) -> tuple:
    return ("Stream health", [["stream", "rate (Hz, nominal)", "inter-arrival p50 / p99 max (ms)", "jitter p95 (ms)",
                               "age max (ms)", "drops", "duplicates", "reorders", "missing / stale frames",
                               "clock uncertainty max (ms)"]] +
            [[s, f"{_num(h.measured_rate_hz_median, '.2f')} ({h.nominal_rate_hz:g})",
              f"{_ms(h.inter_arrival_p50_s_median)} / {_ms(h.inter_arrival_p99_s_max)}", _ms(h.jitter_p95_s_max),
              _ms(h.age_max_s), str(h.drops), str(h.duplicates), str(h.reorders),
              f"{h.missing_frames} / {h.stale_frames}", _ms(h.clock_uncertainty_s_max)]
             for s, h in manifest.streams.items()])


def manifest_sections(manifest: ReleaseManifest) -> list[tuple]:
    """The manifest's seed 000 section 7.3 summaries, one table each."""
    features = [["feature", "unit", "frame", "shape", "measured min .. max", "limit min .. max"]]
    for key, f in manifest.features.items():
        r = f.range
        measured = "unknown" if r.measured_min is None else f"{min(r.measured_min):.4g} .. {max(r.measured_max):.4g}"
        limit = r.limit_source if r.limit_min is None else f"{min(r.limit_min):.4g} .. {max(r.limit_max):.4g}"
        features.append([key, f.unit, str(f.frame), str(f.shape), measured, limit])
    calibration = [["epoch", "category", "algorithm", "residual", "released episodes"]]
    calibration += [[e.epoch_id, e.category, f"{e.algorithm} ({e.algorithm_version})",
                     f"{e.residual['rms_px']:.3f} px" if (e.residual or {}).get("rms_px") is not None else "unknown",
                     str(e.released_episodes)] for e in manifest.calibration.epochs]
    calibration += [[f"({category})", category, "none", reason, "0"]
                    for category, reason in manifest.calibration.not_calibrated.items()]
    p = manifest.projection
    projection = [["measure", "value"], ["sent commands", str(p.sent_commands)],
                  ["projected fraction", _num(p.projected_fraction, ".4f")]]
    projection += [[f"rejection code {c}", f"{n.count} ({n.fraction:.4f})"] for c, n in p.by_rejection_code.items()]
    projection += [["|delta| p95 / max, projected (rad)",
                    f"{_num(p.delta_rad_projected.p95, '.4g')} / {_num(p.delta_rad_projected.max, '.4g')}"
                    if p.delta_rad_projected.count else "no command was projected"]]
    projection += [[f"saturation {s.stream}.{s.column}", f"{s.at_lower + s.at_upper} of {s.samples} "
                    f"({s.fraction:.4f}; {s.limit_source})"] for s in p.saturation]
    projection += [["unknown", u] for u in p.unknown]
    a = manifest.authority
    authority = [["measure", "value"]]
    authority += [[f"time in {state} (s)", f"{d:.2f} ({a.episodes_in_state[state]} episodes)"]
                  for state, d in a.duration_s.items() if a.episodes_in_state[state]]
    authority += [["interventions (accepted)", f"{a.interventions} ({a.interventions_accepted})"],
                  ["intervention latency p50 / max (s)",
                   f"{_num(a.intervention_latency_s.p50)} / {_num(a.intervention_latency_s.max)}"
                   if a.intervention_latency_s.count else "no accepted intervention"]]
    authority += [[f"{kind} events", f"{n} ({a.episodes_with_safety_event[kind]} episodes)"]
                  for kind, n in a.safety_counts.items()]
    authority += [[f"unknown {field}", f"{len(uuids)} episodes"] for field, uuids in a.unknown_episodes.items()]
    o = manifest.outcome
    outcome = [["measure", "value"], ["evaluated episodes", f"{o.evaluated} of {o.episodes}"],
               ["task success", f"{o.task_success} ({_num(o.task_success_rate)})"],
               ["unassisted success", f"{o.unassisted_success} ({_num(o.unassisted_success_rate)})"],
               ["intervention-assisted success", f"{o.assisted_success} ({_num(o.assisted_success_rate)})"
                if o.assisted_success_rate is not None else "no episode had an intervention"],
               ["operator / evaluator disagreements", str(len(o.operator_evaluator_disagreements))]]
    outcome += [[f"termination {k}", str(n)] for k, n in o.termination.items()]
    outcome += [[f"failure {k}", str(n)] for k, n in o.failure.items()]
    r = manifest.reset
    reset = [["measure", "value"], ["duration p50 / max (s)", f"{_num(r.duration_s.p50, '.2f')} / "
                                                               f"{_num(r.duration_s.max, '.2f')}"],
             ["manual adjustments", str(r.manual_adjustments)]]
    reset += [[f"actor {k}", str(n)] for k, n in r.actor.items()]
    reset += [[f"reason: {k}", str(n)] for k, n in r.reason.items()]
    reset += [[f"initial-state bin {k}", str(n)] for k, n in r.initial_state_bin.items()]
    splits = [["split", "holdout unit", "train", "test", "overlap audit", "train-only stats"]]
    splits += [[name, s.holdout_unit, str(s.train), str(s.test), "empty" if s.overlap_audit_empty else "OVERLAP",
                f"{s.train_stats_file} ({s.train_stats_sha256[:12]})" if s.train_stats_sha256
                else f"{s.train_stats_file} (absent when the manifest was written)"]
               for name, s in manifest.splits.items()]
    gates = [["gate", "passed", "verdicts (all assessed episodes)", "failed checks", "report sha256"]]
    gates += [[g.gate, str(g.passed), ", ".join(f"{k} {n}" for k, n in g.verdict_counts.items()),
               ", ".join(c for c, ok in g.checks.items() if not ok) or "none", g.report_sha256[:12]]
              for g in manifest.gates.values()]
    return [("Observation/action dictionary", features), ("Calibration-epoch manifest", calibration),
            ("Projection and saturation (raw -> mapped -> sent)", projection),
            ("Authority, interventions and safety events", authority), ("Task outcome", outcome),
            ("Resets", reset), ("Release splits and train-only statistics", splits),
            ("Replay and gate reports in the manifest", gates)]


def not_applicable_section(skipped: list[StageNotApplicable], gates: list[GateReport]) -> tuple:
    """What no stage could do with this source, and why: reported, never faked."""
    rows = [["stage or gate", "item", "reason"]]
    rows += [[f"gate {g.gate}", n.item, n.reason] for g in gates for n in g.not_applicable]
    rows += [[s.stage, "(whole stage)", s.reason] for s in skipped]
    return ("Not applicable", rows)


def coverage_section(cover: Coverage) -> tuple[str, MarkedTable]:
    empty = cover.empty_cells
    rows = [[*cover.dimensions, "collected", "admitted"]]
    rows += [[short_epoch(c.values[d]) if d == "calibration_epoch" else c.values[d] for d in cover.dimensions]
             + [str(c.collected) if c.collected else "0 (empty)", str(c.admitted)] for c in cover.cells]
    marked = frozenset(i + 1 for i, c in enumerate(cover.cells) if c.collected == 0)
    return (f"Coverage: {len(empty)} of {len(cover.cells)} cells empty "
            f"({' x '.join(f'{len(cover.values[d])} {d}' for d in cover.dimensions)}; the next collection plan)",
            MarkedTable(rows, marked, "highlighted rows: cells nobody collected"))


def episode_verdicts(gates: list[GateReport]) -> dict[str, tuple[str, list[str]]]:
    """uuid -> (worst verdict over the gates, reasons as gate:code)."""
    out = {}
    for uuid in dict.fromkeys(v.episode_uuid for g in gates for v in g.episodes):
        per_gate = [(g.gate, g.verdict_of(uuid)) for g in gates]
        worst = max((v.verdict for _, v in per_gate if v), key=VERDICT_ORDER.index)
        out[uuid] = (worst.value, [f"{gate}:{r.code}" for gate, v in per_gate if v for r in v.reasons])
    return out


def timeline_order(uuids: list[str], verdicts: dict[str, tuple[str, list[str]]], released: set[str],
                   cap: int | Literal["all"]) -> list[str]:
    """Which episodes get a timeline: with a cap, non-pass episodes first (they are what a reviewer opens the
    report for), then released ones, then the rest, each group in aligned order."""
    def rank(uuid):
        verdict = verdicts.get(uuid, ("unknown", []))[0]
        return 0 if verdict != "pass" else 1 if uuid in released else 2
    ordered = sorted(uuids, key=rank)
    return ordered if cap == "all" else ordered[:cap]


def timeline_section(store: RawStore, records: dict, verdicts: dict[str, tuple[str, list[str]]],
                     released: set[str], cap: int | Literal["all"]) -> list[tuple]:
    index = read_model(ALIGNED / "index.json", AlignedIndex)
    by_uuid = {e.episode_uuid: e for e in index.episodes}
    chosen = timeline_order(list(by_uuid), verdicts, released, cap)
    figures = []
    for i, uuid in enumerate(chosen):
        progress("report", i + 1, len(chosen), f"timeline {uuid[:8]}")
        entry, record = by_uuid[uuid], records[uuid]
        verdict, reasons = verdicts.get(uuid, ("not assessed", []))
        who = " / ".join(str(x) for x in (record.operator_id, record.scene_id, record.object_instance)
                         if x is not None)
        title = (f"{uuid[:8]}  {who}  —  {'released' if uuid in released else 'not released'}, {verdict}"
                 + (f": {'; '.join(reasons)}" if reasons else ""))
        file = ALIGNED / "episodes" / entry.file
        data = report_plots.episode_timeline(read_table(file), entry, record, title, file)
        figures.append(ReportFigure(title, f"{FIGURES}/timeline_{uuid}.png",
                                    report_plots.png_bytes(report_plots.timeline_figure(data))))
    left_out = len(by_uuid) - len(chosen)
    heading = (f"Episode timelines ({len(chosen)} of {len(by_uuid)} aligned episodes"
               + (f"; report.timeline_episodes={cap} leaves {left_out} out" if left_out else "") + ")")
    sections = [(heading, figures or "No episode was aligned.")]
    if index.unaligned:
        sections.append(("Episodes without a timeline", [["episode", "code", "detail"]] +
                         [[u.episode_uuid[:8], u.code, u.detail] for u in index.unaligned]))
    return sections


def drift_sections(registry: CalibrationRegistry, records: dict) -> list[tuple]:
    if not registry.probes:
        return [("Calibration drift trends", "No drift probe was recorded for these blocks "
                                             "(uncalibrated or imported): no trend can be drawn.")]
    rows = [["block", "camera", "epoch", "probes open .. close (min)", "translation (mm/min)", "rotation (deg/min)",
             "limit crossed (min)", "quarantined episodes"]]
    rows += [[d.block_id, d.camera, d.epoch_id, f"{d.t_open / 60:.2f} .. {d.t_close / 60:.2f}",
              _num(d.translation_rate_mm_per_min, ".4f"), _num(d.rotation_rate_deg_per_min, ".5f"),
              "not crossed" if d.t_threshold_crossing is None else f"{d.t_threshold_crossing / 60:.2f}",
              ", ".join(u[:8] for u in d.quarantined_episodes) or "none"] for d in registry.drift]
    starts = {uuid: r.t_start for uuid, r in records.items()}
    figures = [ReportFigure(f"camera.{series.camera}: probe residual and camera motion against the epoch, with the "
                            "threshold, the linear trend's crossing and the episodes on the same time axis",
                            f"{FIGURES}/drift_{series.camera}.png",
                            report_plots.png_bytes(report_plots.drift_figure(series)))
               for series in report_plots.drift_series(registry, starts)]
    return [("Calibration drift trends", rows), ("Calibration drift plots", figures)]


def closed_loop_section(evaluation: EvalMetrics) -> tuple:
    closed = evaluation.closed_loop
    if closed is None:
        return ("Closed-loop evaluation", "not run: metrics/evaluate.json has no closed-loop results for this "
                                          "release.")
    failures = list(TaskFailure)
    rows = [["condition", "policy split", "objects", "scenes", "trials", "unassisted success", "assisted success",
             "unassisted success rate", "projected fraction", *(f"failure {f.value}" for f in failures)]]
    rows += [[name, c.policy_split, ", ".join(c.object_instances), ", ".join(c.scene_ids), str(c.trials),
              str(c.success_unassisted), str(c.success_assisted), f"{c.success_rate_unassisted:.3f}",
              f"{c.projected_fraction:.4f}", *(str(c.failures.get(f, 0)) for f in failures)]
             for name, c in closed.conditions.items()]
    return (f"Closed-loop evaluation ({closed.execution} execution, at most {closed.max_duration_s:g} s per trial; "
            "failure taxonomy per condition)", rows)


def short_epoch(value: str) -> str:
    """An episode's epoch key joins one epoch id per entity (entity@epoch); show the distinct epochs once."""
    return "|".join(sorted({part.split("@", 1)[-1] for part in value.split("|")}))


def build_sections(cfg: ReportConfig) -> list[tuple]:
    """Sections as (heading, body); a body is text, table rows with a header row, a :class:`MarkedTable` or a
    list of :class:`ReportFigure`; rendered to both formats."""
    no_release = read_not_applicable(RELEASE.parent)
    registry = read_model(REGISTRY, CalibrationRegistry)
    store = RawStore(RAW_STORE)
    records = {uuid: store.record(uuid) for uuid in store.episode_uuids}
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
        sections.extend(manifest_sections(manifest))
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
    sections.extend(drift_sections(registry, records))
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
    released = set() if no_release is not None else {e.episode_uuid for e in manifest.episodes}
    sections.extend(timeline_section(store, records, episode_verdicts(gates), released, cfg.timeline_episodes))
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
    sections.append(("Training (one checkpoint per split question, authority-aware targets)",
                     [["split", "steps", "final loss", "steps/s", "train episodes", "train frames", "samples",
                       "targets", "masked targets (reason: rows)", "excluded inputs (reason: rows)"]] +
                     [[name, str(train.steps), f"{m.final_loss:.4f}", f"{m.steps_per_s:.2f}", str(m.train_episodes),
                       str(m.train_frames), str(m.sample_rows), str(m.target_rows),
                       "; ".join(f"{k}: {v}" for k, v in m.target_excluded.items()) or "none",
                       "; ".join(f"{k}: {v}" for k, v in m.sample_excluded.items()) or "none"]
                      for name, m in train.splits.items()]))
    sections.append(("Offline evaluation", [["split", "episodes", "frames", "position L1 (mm)", "rotation L1 (deg)",
                                             "gripper L1"]] +
                     [[m.split, str(m.test_episodes), str(m.frames), f"{m.position_l1_mm:.1f}",
                       f"{m.rotation_l1_deg:.2f}", f"{m.gripper_l1:.3f}"] for m in evaluation.offline.values()]))
    sections.append(closed_loop_section(evaluation))
    return sections


def to_markdown(title: str, sections) -> str:
    lines = [f"# {title}", ""]
    for heading, body in sections:
        lines += [f"## {heading}", ""]
        if isinstance(body, str):
            lines += [body, ""]
            continue
        if isinstance(body, MarkedTable):
            lines += [f"({body.legend}: marked **EMPTY**)", ""]
            body = [row + (["**EMPTY**"] if i in body.marked else [""]) if i else row + ["empty"]
                    for i, row in enumerate(body.rows)]
        elif body and isinstance(body[0], ReportFigure):
            for figure in body:
                lines += [f"![{figure.caption}]({figure.file})", "", f"*{figure.caption}*", ""]
            continue
        lines.append("| " + " | ".join(body[0]) + " |")
        lines.append("|" + "---|" * len(body[0]))
        lines += ["| " + " | ".join(c.replace("|", "/") for c in row) + " |" for row in body[1:]]
        lines.append("")
    return "\n".join(lines)


def _html_table(rows: list[list[str]], marked: frozenset[int] = frozenset()) -> list[str]:
    parts = ["<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in rows[0]) + "</tr>"]
    for i, row in enumerate(rows[1:], start=1):
        css = " class='empty-cell'" if i in marked else ""
        parts.append(f"<tr{css}>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>")
    parts.append("</table>")
    return parts


def to_html(title: str, sections) -> str:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1150px}table{border-collapse:collapse;"
             "margin-bottom:1.5em}td,th{border:1px solid #999;padding:3px 8px;font-size:13px}"
             "th{background:#e8eef5}h2{border-bottom:2px solid #36c;padding-top:.5em}"
             "tr.empty-cell td{background:#fde0dd;color:#a50f15;font-weight:bold}"
             ".legend{font-size:12px;color:#a50f15}figure{margin:0 0 2em 0}"
             "figure img{width:100%;border:1px solid #ccc}figcaption{font-size:12px;color:#333}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    for heading, body in sections:
        slug = heading.lower().split(":")[0].split("(")[0].strip().replace(" ", "-")
        parts.append(f"<section id='{html.escape(slug)}'><h2>{html.escape(heading)}</h2>")
        if isinstance(body, str):
            parts.append(f"<p>{html.escape(body)}</p>")
        elif isinstance(body, MarkedTable):
            parts.append(f"<p class='legend'>{html.escape(body.legend)}</p>")
            parts += _html_table(body.rows, body.marked)
        elif body and isinstance(body[0], ReportFigure):
            for figure in body:
                data = base64.b64encode(figure.png).decode("ascii")
                parts.append(f"<figure><img alt='{html.escape(figure.caption)}' src='data:image/png;base64,{data}'>"
                             f"<figcaption>{html.escape(figure.caption)}</figcaption></figure>")
        else:
            parts += _html_table(body)
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts)


def figures_of(sections) -> list[ReportFigure]:
    return [f for _, body in sections if isinstance(body, list) and body and isinstance(body[0], ReportFigure)
            for f in body]


def main() -> None:
    params = load_params(ReportParams)
    sections = build_sections(params.report)
    version = "none" if read_not_applicable(RELEASE.parent) else read_model(RELEASE, ReleaseManifest).version
    title = f"{params.report.title} — release {version}"
    with atomic_outputs(OUT, SUMMARY) as (out, summary):
        out.mkdir(parents=True)
        (out / FIGURES).mkdir()
        figures = figures_of(sections)
        for figure in figures:
            (out / figure.file).write_bytes(figure.png)
        (out / "report.md").write_text(to_markdown(title, sections))
        (out / "report.html").write_text(to_html(title, sections))
        write_json(summary, {"sections": len(sections), "figures": len(figures), "release": version})


if __name__ == "__main__":
    run_stage("report", main)
