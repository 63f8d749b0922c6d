"""The audit report as JSON (for machines and CI) and Markdown (for people)."""

from __future__ import annotations

import json

from demogate.audit.runner import AuditReport


def to_json(report: AuditReport) -> str:
    return json.dumps(report.to_dict(), indent=2, default=float) + "\n"


def _cell(value) -> str:
    return "" if value is None else str(value).replace("|", "\\|").replace("\n", " ")


def to_markdown(report: AuditReport) -> str:
    c = report.counts
    lines = [f"# Dataset audit: `{report.dataset}`", "",
             f"{report.episodes} episodes, {report.frames} frames, robot model: {report.robot or 'none'}; "
             f"{c.get('error', 0)} error(s), {c.get('warning', 0)} warning(s), {c.get('info', 0)} note(s) "
             f"in {report.seconds:.2f} s.", ""]
    if report.findings:
        lines += ["| severity | check | episode | file | feature | message |", "|---|---|---|---|---|---|"]
        lines += [f"| {f.severity.name.lower()} | {f.check} | {_cell(f.episode)} | {_cell(f.file)} | "
                  f"{_cell(f.feature)} | {_cell(f.message)} |" for f in report.findings]
    else:
        lines.append("No findings.")
    lines += ["", f"Checks run: {', '.join(report.ran) or 'none'}.", ""]
    if report.skipped:
        lines += ["| check not applied | why |", "|---|---|"]
        lines += [f"| {s.check} | {_cell(s.reason)} |" for s in report.skipped]
    return "\n".join(lines) + "\n"
