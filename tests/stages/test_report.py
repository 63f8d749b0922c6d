import importlib.metadata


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
