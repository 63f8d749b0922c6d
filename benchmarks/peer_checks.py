"""Peer LeRobot dataset checkers on a release: does it pass them without an error finding?

Runs every peer installed in benchmarks/peers/.venv (``bash benchmarks/peers/setup.sh``) -- lerobot-doctor,
robovet and robot-data-audit (rda) -- on a copy of a LeRobot v3 dataset (no tool can touch the original;
the copy's bytes are checked afterwards too), sorts each tool's findings into errors and warnings by the
tool's own severity, and prints them with the reasons below.

A peer counts as **clean** when it reports no error finding at all. An error finding that is wrong about
a valid LeRobot v3 dataset is listed in FALSE_POSITIVES with the check, the field and why; the tool still
reports it, so that peer does not count as clean. Exit code 0 when at least ``--require`` peers (default
2) are clean, 1 otherwise, 2 when fewer peers than that are installed.

    python benchmarks/peer_checks.py data/release/dataset [--require 2] [--json OUT]

Warnings are content, not defects, on a clean demogate release (each explained in WARNING_NOTES):
lerobot-doctor's 65 warnings on the tiny release are 52 "Data Distribution" + 12 "Anomaly Detection"
messages about constant or rare values in the ``demogate.*`` bookkeeping features (41 on the mask flags
alone), and one about the gripper target resting at 1.0; the default release adds two on contact-force
spikes. A warning no note explains is printed as "unexplained" for a person to look at.

Measured on the tiny release (experiment=tiny): lerobot-doctor 0 errors / 65 warnings, robot-data-audit
0 errors / 4 warnings (idle ratio), robovet 1 error (STATS-303, a documented false positive, so robovet
does not count as clean). robovet's STATS-302 (per-episode std of constant float32 columns ~1e-5 instead
of 0: LeRobot's float32 mean-of-squares) was right; demogate.release_stats now writes exact per-episode
statistics.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PEER_BIN = REPO / "benchmarks" / "peers" / ".venv" / "bin"


@dataclass(frozen=True)
class Finding:
    tool: str
    check: str
    level: str  # "error" | "warning"
    text: str
    episodes: tuple[int, ...] = ()


@dataclass(frozen=True)
class FalsePositive:
    tool: str
    check: str
    field: str
    reason: str


FALSE_POSITIVES = [
    FalsePositive(
        "robovet", "STATS-303", "meta/stats.json min/max of every numeric feature",
        "robovet recomputes min/max over ALL episodes and requires meta/stats.json to equal them. A demogate "
        "release deliberately holds the train-only statistics of the primary split there (convert."
        "stats_split; per split in meta/demogate_stats/<split>.json), so normalisation never sees held-out "
        "episodes. LeRobot v3 prescribes no episode set for stats.json: LeRobotDatasetMetadata loads it as "
        "given and the policy normalisers take any stats dict; held-out episodes lying outside the train "
        "range is the expected result, not stale stats."),
]

# (tool, check pattern, text pattern, why this warning describes valid content on a clean release)
WARNING_NOTES = [
    ("lerobot-doctor", r"Data Distribution|Anomaly Detection", r"demogate\.mask_",
     "per-stream flags (pad, missing, repeated, interpolated, stale): on a clean stream most never fire "
     "(constant 0) and joint_state/force interpolated is always 1 (linearly resampled); a rare flag shows "
     "as a >10 std 'outlier'. A flag that does not change is the clean state, not a stuck sensor."),
    ("lerobot-doctor", r"Data Distribution|Anomaly Detection", r"demogate\.uncertainty",
     "per-stream time-uncertainty bound (clock + exposure + transport): constant within one clock epoch."),
    ("lerobot-doctor", r"Data Distribution|Anomaly Detection", r"demogate\.projection_delta",
     "sent minus mapped command: zero wherever the safety projection left the command unchanged, i.e. "
     "everywhere in a clean run."),
    ("lerobot-doctor", r"Data Distribution|Anomaly Detection", r"demogate\.authority",
     "authority code: one holder for the whole episode when no takeover happens."),
    ("lerobot-doctor", r"Data Distribution|Anomaly Detection", r"demogate\.action_raw",
     "raw teleop device axes: the rotation axes the task never uses stay at 0."),
    ("lerobot-doctor", r"Data Distribution|Anomaly Detection", r"demogate\.age",
     "per-stream sample age: its rare spikes are the frames right after a dropped source sample, "
     "which the stale/repeated masks also flag."),
    ("lerobot-doctor", r"Data Distribution", r"demogate\.wrench",
     "force/torque at the tool: contact during insertion gives short spikes far above the free-space "
     "spread (> 10 std of a signal that is near-constant most of the episode)."),
    ("lerobot-doctor", r"Action Quality|Anomaly Detection", r"action\[7\]",
     "action[7] is the gripper target (closed fraction): it rests at 1.0 while the peg is held."),
    ("robot-data-audit", r"idle_ratio", r".",
     "the share of frames with little joint motion (approach and settle phases); rda rates it 'review', "
     "its informational level."),
]


@dataclass
class ToolRun:
    tool: str
    command: list[str]
    exit_code: int
    findings: list[Finding] = field(default_factory=list)
    unchanged: bool = True

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.level == "error"]

    @property
    def clean(self) -> bool:
        return not self.errors


def _episodes_in(text: str) -> tuple[int, ...]:
    return tuple(sorted({int(n) for n in re.findall(r"[Ee]pisodes?\s+(\d+)", text)}))


def parse_doctor(stdout: str, _: Path) -> list[Finding]:
    report = json.loads(stdout[stdout.index("{"):])
    return [Finding("lerobot-doctor", check["name"], "error" if m["severity"] == "FAIL" else "warning",
                    m["message"], _episodes_in(m["message"]))
            for check in report["checks"] for m in check["messages"] if m["severity"] in ("WARN", "FAIL")]


def parse_robovet(_: str, out: Path) -> list[Finding]:
    report = json.loads(out.read_text())
    return [Finding("robovet", r["check_id"], "error" if r["severity"] == "FAIL" else "warning",
                    f"{r['title']}: {r['summary']} {' '.join(r.get('details') or [])}".strip(),
                    tuple(r.get("episodes") or ()))
            for r in report["results"] if r["severity"] in ("WARN", "FAIL")]


def parse_rda(_: str, out: Path) -> list[Finding]:
    # rda's levels: pass / na / skipped, "review" (statistical anomaly for a human to look at) and
    # "exclude" / "fail" (deterministic error: structurally unusable data).
    report = json.loads(out.read_text())
    findings = []
    for ep in report["episodes"]:
        for name, metric in ep["metrics"].items():
            status = (metric.get("assessment") or {}).get("status")
            if status in ("review", "exclude", "fail"):
                findings.append(Finding("robot-data-audit", name, "warning" if status == "review" else "error",
                                        metric.get("message") or "", (int(ep["episode_index"]),)))
        if str(ep.get("verdict", "")).lower() == "exclude":
            findings.append(Finding("robot-data-audit", "verdict", "error", "episode excluded",
                                    (int(ep["episode_index"]),)))
    return findings


def peers(root: Path, out_dir: Path) -> dict[str, tuple[list[str], Path | None, callable]]:
    table = {}
    if (PEER_BIN / "lerobot-doctor").exists():
        table["lerobot-doctor"] = ([str(PEER_BIN / "lerobot-doctor"), "check", str(root), "--json"], None,
                                   parse_doctor)
    if (PEER_BIN / "robovet").exists():
        out = out_dir / "robovet.json"
        table["robovet"] = ([str(PEER_BIN / "robovet"), "doctor", str(root), "--json", str(out)], out, parse_robovet)
    if (PEER_BIN / "rda").exists():
        out = out_dir / "rda.json"  # rda writes its report inside the dataset unless told otherwise
        table["robot-data-audit"] = ([str(PEER_BIN / "rda"), "audit", str(root), "--format", "json", "-o", str(out)],
                                     out, parse_rda)
    return table


def _hashes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def run_peers(dataset: Path) -> list[ToolRun]:
    if not (dataset / "meta" / "info.json").is_file():
        raise SystemExit(f"{dataset / 'meta/info.json'}: not found: give a LeRobot v3 dataset root")
    with tempfile.TemporaryDirectory(prefix="peer-checks-") as tmp:
        root = shutil.copytree(dataset, Path(tmp) / "dataset")
        before = _hashes(root)
        runs = []
        for tool, (command, out, parse) in peers(root, Path(tmp)).items():
            proc = subprocess.run(command, capture_output=True, text=True, cwd=tmp, timeout=1800)
            if out is not None and not out.is_file():
                raise RuntimeError(f"{tool} wrote no report (exit {proc.returncode}): {proc.stderr[-2000:]}")
            runs.append(ToolRun(tool, command, proc.returncode, parse(proc.stdout, out), _hashes(root) == before))
        return runs


def false_positive(finding: Finding) -> FalsePositive | None:
    return next((fp for fp in FALSE_POSITIVES if fp.tool == finding.tool and fp.check == finding.check), None)


def warning_note(finding: Finding) -> str | None:
    for tool, check, text, why in WARNING_NOTES:
        if tool == finding.tool and re.search(check, finding.check) and re.search(text, finding.text):
            return why
    return None


def summary(runs: list[ToolRun]) -> dict:
    out = {}
    for r in runs:
        notes: dict[str, int] = {}
        unexplained = []
        for f in r.findings:
            if f.level != "warning":
                continue
            note = warning_note(f)
            if note is None:
                unexplained.append(f"{f.check}: {f.text}")
            else:
                notes[note] = notes.get(note, 0) + 1
        out[r.tool] = {
            "exit_code": r.exit_code, "unchanged": r.unchanged, "clean": r.clean,
            "errors": [{**asdict(f), "false_positive": (fp := false_positive(f)) and asdict(fp)} for f in r.errors],
            "warnings": sum(f.level == "warning" for f in r.findings),
            "warnings_explained": notes, "warnings_unexplained": unexplained,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="LeRobot v3 dataset root (e.g. data/release/dataset)")
    parser.add_argument("--require", type=int, default=2, help="clean peers needed for exit code 0")
    parser.add_argument("--json", type=Path, help="write the summary here")
    args = parser.parse_args(argv)
    runs = run_peers(args.dataset)
    result = summary(runs)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    for tool, r in result.items():
        state = "clean" if r["clean"] else f"{len(r['errors'])} error finding(s)"
        print(f"{tool}: {state}, {r['warnings']} warning(s), exit {r['exit_code']}"
              + ("" if r["unchanged"] else ", CHANGED THE DATASET"))
        for e in r["errors"]:
            print(f"  error {e['check']}: {e['text'][:300]}")
            if e["false_positive"]:
                print(f"    false positive ({e['false_positive']['field']}): {e['false_positive']['reason']}")
        for note, n in r["warnings_explained"].items():
            print(f"  {n:>3} warning(s): {note}")
        for text in r["warnings_unexplained"]:
            print(f"  unexplained warning {text[:300]}")
    clean = [t for t, r in result.items() if r["clean"] and r["unchanged"]]
    print(f"clean peers: {len(clean)} of {len(result)} ({', '.join(clean) or 'none'}); required {args.require}")
    if len(result) < args.require:
        print("fewer peers installed than required: bash benchmarks/peers/setup.sh", file=sys.stderr)
        return 2
    return 0 if len(clean) >= args.require else 1


if __name__ == "__main__":
    sys.exit(main())
