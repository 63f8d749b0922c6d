import base64
import importlib.metadata
import io
import re
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgb


def test_report_prints_versions_and_dataset_version(tiny_project):
    md = (tiny_project / "reports/release/report.md").read_text()
    html = (tiny_project / "reports/release/report.html").read_text()
    for text in (md, html):
        assert "release 1.0.0" in text
        assert importlib.metadata.version("lerobot") in text and importlib.metadata.version("mujoco") in text
        for section in ("Verdicts", "Calibration epochs", "Splits", "Offline evaluation", "Gate A"):
            assert section in text


def test_report_prints_the_corruption_suite_table(tiny_project):
    from demogate.corruption_table import DETECTIONS

    md = (tiny_project / "reports/release/report.md").read_text()
    section = md[md.index("## Corruption suite"):]
    for d in DETECTIONS:
        assert f"| {d.defect} | {d.gate} |" in section and d.reason in section


def test_report_shows_the_release_manifest_sections_with_their_figures(tiny_project):
    from demogate.io import read_model
    from schemas.release import ReleaseManifest

    manifest = read_model(tiny_project / "data/release/manifest.json", ReleaseManifest)
    md = (tiny_project / "reports/release/report.md").read_text()
    for section in ("Observation/action dictionary", "Calibration-epoch manifest", "Projection and saturation",
                    "Authority, interventions and safety events", "Task outcome", "Resets",
                    "Release splits and train-only statistics", "Replay and gate reports in the manifest"):
        assert f"## {section}" in md
    assert f"| sent commands | {manifest.projection.sent_commands} |" in md
    assert f"| protective_stop events | {manifest.authority.safety_counts['protective_stop']} (" in md
    for epoch in manifest.calibration.epochs:
        assert f"| {epoch.epoch_id} | {epoch.category} |" in md


CHROMIUM = Path("/usr/bin/chromium")
KEY_SECTIONS = ("Dataset version", "Pinned dependency versions", "Stream health", "Calibration epochs",
                "Calibration drift trends", "Calibration drift plots", "Verdicts", "Episode timelines", "Coverage",
                "Offline evaluation", "Closed-loop evaluation")


class _Dom(HTMLParser):
    """Section headings and image sources of a rendered page."""

    def __init__(self):
        super().__init__()
        self.headings, self.images, self._in_h2 = [], [], False

    def handle_starttag(self, tag, attrs):
        if tag == "h2":
            self._in_h2 = True
            self.headings.append("")
        elif tag == "img":
            self.images.append(dict(attrs))

    def handle_endtag(self, tag):
        self._in_h2 = self._in_h2 and tag != "h2"

    def handle_data(self, data):
        if self._in_h2:
            self.headings[-1] += data


def _chromium(page: Path, profile: Path, *mode: str) -> subprocess.CompletedProcess:
    assert CHROMIUM.is_file(), "Debian's chromium is missing: scripts/setup_env.sh installs it (apt-get, as root)"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", *mode, "--window-size=1280,4000", page.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_report_html_renders_in_headless_chromium_with_every_key_section(tiny_project, tmp_path):
    from PIL import Image

    from demogate.io import read_model
    from schemas.aligned import AlignedIndex

    page = tiny_project / "reports/release/report.html"
    shot = tmp_path / "report.png"
    _chromium(page, tmp_path / "profile-shot", f"--screenshot={shot}")
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    assert pixels.shape[:2] == (4000, 1280)
    non_white = np.any(pixels < 245, axis=2).mean()
    colours = len(np.unique(pixels.reshape(-1, 3)[::7], axis=0))
    assert pixels.std() > 20 and colours > 50 and non_white > 0.05, (pixels.std(), colours, non_white)

    dom = _Dom()
    dom.feed(_chromium(page, tmp_path / "profile-dom", "--dump-dom").stdout)
    for section in KEY_SECTIONS:
        assert any(h.startswith(section) for h in dom.headings), (section, dom.headings)
    aligned = read_model(tiny_project / "data/aligned/index.json", AlignedIndex)
    timelines = [img for img in dom.images if img.get("alt", "").startswith(tuple(e.episode_uuid[:8]
                                                                                   for e in aligned.episodes))]
    drift_plots = [img for img in dom.images if img.get("alt", "").startswith("camera.")]
    assert len(timelines) == len(aligned.episodes) and len(drift_plots) == 2  # scene and wrist
    assert len(dom.images) == len(timelines) + len(drift_plots)
    for img in dom.images:
        prefix = "data:image/png;base64,"
        assert img["src"].startswith(prefix)
        decoded = Image.open(io.BytesIO(base64.b64decode(img["src"][len(prefix):])))
        assert decoded.width >= 1000 and decoded.height >= 300
    md = (tiny_project / "reports/release/report.md").read_text()
    linked = re.findall(r"!\[[^\]]*\]\((figures/[^)]+\.png)\)", md)
    assert len(linked) == len(dom.images) and all((tiny_project / "reports/release" / f).is_file() for f in linked)


def _tiny_episode(project: Path):
    from demogate.io import read_model, read_table
    from demogate.rawstore import RawStore
    from schemas.aligned import AlignedIndex

    entry = read_model(project / "data/aligned/index.json", AlignedIndex).episodes[0]
    record = RawStore(project / "data/raw_store").record(entry.episode_uuid)
    return read_table(project / "data/aligned/episodes" / entry.file), entry, record


def test_timeline_shows_the_protective_stop_and_authority_change_an_episode_records(tiny_project):
    from demogate import report_plots
    from schemas.common import AuthorityState, SafetyEventKind
    from schemas.raw import AuthorityTransition, SafetyEvent

    table, entry, record = _tiny_episode(tiny_project)
    clean = report_plots.episode_timeline(table, entry, record, "clean")
    assert clean.events == [] and {s.state for s in clean.authority} == {"HUMAN_DEMO", "EPISODE_TERMINATED"}

    stop = record.t_start + 5.0
    def transition(state, before, t):
        return AuthorityTransition(from_state=before, to_state=state, requester="supervisor", approver="supervisor",
                                   reason="force limit", t_event=t, sent_seq=None)
    incident = record.model_copy(update={
        "authority_transitions": [record.authority_transitions[0],
                                  transition(AuthorityState.PROTECTIVE_STOP, AuthorityState.HUMAN_DEMO, stop),
                                  transition(AuthorityState.EPISODE_TERMINATED, AuthorityState.PROTECTIVE_STOP,
                                             record.t_end)],
        "safety_events": [SafetyEvent(kind=SafetyEventKind.PROTECTIVE_STOP, t_event=stop, code="force_limit")]})
    data = report_plots.episode_timeline(table, entry, incident, "incident")
    assert [(s.state, round(s.t0, 6)) for s in data.authority][:2] == [("HUMAN_DEMO", 0.0), ("PROTECTIVE_STOP", 5.0)]
    assert data.authority[1].t1 == pytest.approx(record.t_end - record.t_start)
    assert [(e.kind, e.code, e.t) for e in data.events] == [("protective_stop", "force_limit", pytest.approx(5.0))]

    fig = report_plots.timeline_figure(data)
    texts = {t.get_text() for ax in fig.axes for t in ax.texts}
    assert "protective_stop: force_limit" in texts and "PROTECTIVE_STOP" in texts
    band = fig.axes[4]
    assert any(p.get_facecolor()[:3] == pytest.approx(to_rgb(report_plots.AUTHORITY_COLOURS["PROTECTIVE_STOP"]))
               for p in band.patches)
    marked = [ax for ax in fig.axes[:6] if any(np.allclose(line.get_xdata(), 5.0) for line in ax.get_lines())]
    assert len(marked) == 6  # the event's marker crosses every panel of the shared time axis
    plt.close(fig)
    clean_fig = report_plots.timeline_figure(clean)
    assert not any("protective_stop" in t.get_text() for ax in clean_fig.axes for t in ax.texts)
    plt.close(clean_fig)


def test_timeline_masks_raster_lists_set_masks_and_an_unrecorded_stream(tiny_project):
    from demogate import report_plots

    table, entry, record = _tiny_episode(tiny_project)
    data = report_plots.episode_timeline(table, entry, record, "masks")
    for stream, kind, flags in data.masks:
        assert flags.any() and flags.sum() == entry.stream(stream).mask_counts[kind]
    gone = entry.model_copy(update={"missing_streams": ["force.extra"]})
    assert ("force.extra", "missing") in {(s, k) for s, k, f in report_plots.episode_timeline(
        table, gone, record, "masks").masks if f.all()}


def test_timeline_cap_draws_non_pass_episodes_first():
    from stages.report import timeline_order

    verdicts = {"a": ("pass", []), "b": ("quarantine", ["d:drift"]), "c": ("pass", [])}
    assert timeline_order(["a", "b", "c"], verdicts, {"c"}, 2) == ["b", "c"]
    assert timeline_order(["a", "b", "c"], verdicts, {"c"}, "all") == ["b", "c", "a"]


def test_coverage_empty_cells_stand_out_in_html(tiny_project):
    from demogate.io import read_model
    from schemas.split import Coverage
    from stages.report import coverage_section, to_html

    cover = read_model(tiny_project / "reports/coverage.json", Coverage)
    empty = sum(c.collected == 0 for c in cover.cells)
    assert empty and (tiny_project / "reports/release/report.html").read_text().count("class='empty-cell'") == empty
    full = cover.model_copy(update={"cells": [c for c in cover.cells if c.collected]})
    assert "class='empty-cell'" not in to_html("t", [coverage_section(full)])


def test_closed_loop_section_shows_the_failure_taxonomy_or_says_not_run():
    from schemas.common import TaskFailure
    from schemas.metrics import ClosedLoopCondition, ClosedLoopMetrics, EvalMetrics
    from stages.report import closed_loop_section, to_markdown

    offline_only = EvalMetrics(release_version="1.0.0", offline={})
    assert closed_loop_section(offline_only)[1].startswith("not run")
    failures = {f: 0 for f in TaskFailure} | {TaskFailure.INSERTION_JAM: 3}
    condition = ClosedLoopCondition(condition="new_object", policy_split="split_new_object",
                                    object_instances=["peg_round_18"], scene_ids=["cell_a"], trials=5,
                                    success_unassisted=2, success_assisted=0, success_rate_unassisted=0.4,
                                    failures=failures, projected_fraction=0.01)
    run = offline_only.model_copy(update={"closed_loop": ClosedLoopMetrics(
        execution="blocking", max_duration_s=20.0, conditions={"new_object": condition})})
    md = to_markdown("t", [closed_loop_section(run)])
    header = next(line for line in md.splitlines() if line.startswith("| condition"))
    row = next(line for line in md.splitlines() if line.startswith("| new_object"))
    cells = dict(zip(header.strip("| ").split(" | "), row.strip("| ").split(" | ")))
    assert cells["failure insertion_jam"] == "3" and cells["failure grasp_miss"] == "0"
    assert cells["unassisted success"] == "2" and "blocking execution" in md
