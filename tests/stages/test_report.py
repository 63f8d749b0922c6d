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
