"""demogate-audit against peer LeRobot dataset checkers on one dataset with known injected defects.

Builds (in a temporary directory) a 16-episode Panda LeRobot v3 dataset with LeRobot's own writer and 12
injected defects (tests/fixtures/lerobot_defects.py), runs ``demogate-audit`` and every peer installed in
benchmarks/peers/.venv (``bash benchmarks/peers/setup.sh``) on it, maps each tool's findings onto the
injected defects and prints, side by side: defects found (of 12), false findings, frames per second
(whole process, best of --repeat runs) and ratios against the fastest peer. It also checks that no tool
changed a byte of the dataset.

Clean data: every tool also runs on LeRobot datasets with nothing injected -- the fixture's clean Panda
dataset, and each --clean dataset (copied first, so no tool can touch the original; e.g. the project's
release data/release/dataset) -- and every finding at warning level or above there is a false finding.

Matching: a finding detects a defect when its text names the defect's kind (patterns below) and it names
the defect's episode, or names no episode at all. A finding naming only defective episodes that matches
no kind is a side effect of that defect and counted as neither. Everything else at warning level or above
is a false finding, and so is a clock jump reported as dropped frames (no frame was lost).

    python benchmarks/audit_vs_peers.py [--frames 900] [--small-frames 300] [--repeat 3] [--keep DIR]
                                        [--clean DATASET ...]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from demogate.io import sha256_file  # noqa: E402
from tests.fixtures.lerobot_defects import (  # noqa: E402
    InjectedDefect,
    restrict_stats_to_episodes,
    write_defective_panda,
    write_panda_dataset,
)

PEER_BIN = REPO / "benchmarks" / "peers" / ".venv" / "bin"

# What a finding must say to detect each kind of defect.
KIND_PATTERNS = {
    "non_finite": r"\bnan\b|\binf\b|non.?finite|invalid_values",
    "frozen": r"frozen|identical|stuck|idle",
    "teleport": r"spike|teleport|discontinu|accelerat|velocity|outlier",
    "sign_flip": r"sign",
    "permuted": r"permut|swap|another state",
    "degrees": r"degree|unit|joint.?limit|out of range|outside",
    "drop": r"drop|missing.?frame|dropout|gap",
    "clock_jump": r"clock|timestamp jump|drift|interval|grid|jitter|off the",
    "task_index": r"task",
    "duplicate_across_splits": r"duplicat",
    "video_truncated": r"video|frame.?count|frames in|decod|mp4|\bsegment",
    "stats_leak": r"leak|held.?out|split",
}
# A clock jump loses no frame: calling it a drop is a wrong finding, not a detection.
WRONG_CALLS = {"clock_jump": r"drop|missing.?frame|dropout"}


@dataclass
class ToolFinding:
    tool_check: str
    text: str
    episodes: list[int]


@dataclass
class ToolResult:
    tool: str
    command: list[str]
    findings: list[ToolFinding]
    wall_s: float
    exit_code: int
    unchanged: bool


def _episodes_in(text: str) -> list[int]:
    found = {int(n) for n in re.findall(r"[Ee]pisodes?\s+(\d+)", text)}
    found |= {int(n) for n in re.findall(r"\bep\s*(\d+)", text)}
    for group in re.findall(r"[Ee]pisodes?[^\[\]]{0,40}\[([\d,\s()]+)\]", text):
        found |= {int(n) for n in re.findall(r"\d+", group)}
    return sorted(found)


def parse_demogate(out: Path) -> list[ToolFinding]:
    report = json.loads(out.read_text())
    return [ToolFinding(f["check"], f"{f['check']} {f['feature'] or ''} {f['message']}",
                        [f["episode"]] if f["episode"] is not None else [])
            for f in report["findings"] if f["severity"] in ("warning", "error")]


def parse_doctor(stdout: str) -> list[ToolFinding]:
    report = json.loads(stdout[stdout.index("{"):])
    return [ToolFinding(check["name"], f"{check['name']} {m['message']}", _episodes_in(m["message"]))
            for check in report["checks"] for m in check["messages"] if m["severity"] in ("WARN", "FAIL")]


def parse_robovet(out: Path) -> list[ToolFinding]:
    report = json.loads(out.read_text())
    findings = []
    for r in report["results"]:
        if r["severity"] not in ("WARN", "FAIL"):
            continue
        text = f"{r['check_id']} {r['title']} {r['summary']} {' '.join(r.get('details') or [])}"
        findings.append(ToolFinding(r["check_id"], text, sorted(set(r.get("episodes") or []) |
                                                                 set(_episodes_in(text)))))
    return findings


def parse_rda(out: Path) -> list[ToolFinding]:
    report = json.loads(out.read_text())
    findings = []
    for ep in report["episodes"]:
        for name, metric in ep["metrics"].items():
            status = (metric.get("assessment") or {}).get("status")
            if status not in (None, "pass", "na"):
                findings.append(ToolFinding(name, f"{name} {metric.get('message', '')}", [int(ep["episode_index"])]))
    return findings


def score(findings: list[ToolFinding], defects: list[InjectedDefect]) -> tuple[set[str], int, int]:
    """(defects detected, false findings, side effects on defective episodes)."""
    defective = {d.episode for d in defects if d.episode is not None}
    detected, false, side = set(), 0, 0
    for f in findings:
        text = f.text.lower()
        wrong = any(d.episode in f.episodes and d.name in WRONG_CALLS and re.search(WRONG_CALLS[d.name], text)
                    for d in defects)
        hits = {d.name for d in defects if re.search(KIND_PATTERNS[d.name], text)
                and (d.episode is None or not f.episodes or d.episode in f.episodes)}
        if wrong:
            hits.discard("clock_jump")
            false += 1
        if hits:
            detected |= hits
        elif not wrong:
            if f.episodes and set(f.episodes) <= defective:
                side += 1
            else:
                false += 1
    return detected, false, side


def _hashes(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}


def run_tool(tool: str, command: list[str], root: Path, repeat: int, env: dict) -> tuple[float, int, str]:
    best, code, stdout = float("inf"), 0, ""
    for _ in range(repeat):
        start = time.perf_counter()
        proc = subprocess.run(command, capture_output=True, text=True, env=env, cwd=REPO)
        best = min(best, time.perf_counter() - start)
        code, stdout = proc.returncode, proc.stdout
    return best, code, stdout


def tools(root: Path, out_dir: Path) -> dict[str, tuple[list[str], callable]]:
    ours_json = out_dir / "demogate-audit.json"
    decoded_json = out_dir / "demogate-audit-decoded.json"

    def ours(out: Path, *extra: str) -> list[str]:
        return [sys.executable, "-m", "demogate.audit", str(root), "--robot", "panda", "--json", str(out),
                "--md", str(out.with_suffix(".md")), *extra]

    table = {"demogate-audit": (ours(ours_json), lambda stdout: parse_demogate(ours_json)),
             "demogate-audit --decode-video": (ours(decoded_json, "--decode-video"),
                                               lambda stdout: parse_demogate(decoded_json))}
    if (PEER_BIN / "lerobot-doctor").exists():
        table["lerobot-doctor 0.2.0"] = ([str(PEER_BIN / "lerobot-doctor"), "check", str(root), "--json"],
                                         parse_doctor)
    if (PEER_BIN / "robovet").exists():
        rv = out_dir / "robovet.json"
        table["robovet 0.2.2"] = ([str(PEER_BIN / "robovet"), "doctor", str(root), "--json", str(rv)],
                                  lambda stdout: parse_robovet(rv))
    if (PEER_BIN / "rda").exists():
        # rda writes its report inside the dataset unless told otherwise.
        rda = out_dir / "rda.json"
        table["robot-data-audit 0.11.0"] = ([str(PEER_BIN / "rda"), "audit", str(root), "--format", "json",
                                             "-o", str(rda)], lambda stdout: parse_rda(rda))
    return table


def _run_all(root: Path, out_dir: Path, repeat: int, env: dict) -> list[ToolResult]:
    before = _hashes(root)
    results = []
    for tool, (command, parse) in tools(root, out_dir).items():
        wall, code, stdout = run_tool(tool, command, root, repeat, env)
        results.append(ToolResult(tool, command, parse(stdout), wall, code, _hashes(root) == before))
    return results


def _build(root: Path, frames: int) -> tuple[list[InjectedDefect], int]:
    start = time.perf_counter()
    defects = write_defective_panda(root, frames=frames)
    total = json.loads((root / "meta/info.json").read_text())["total_frames"]
    print(f"dataset: {root} ({total} frames, {len(defects)} injected defects, written in "
          f"{time.perf_counter() - start:.1f} s)")
    return defects, total


def _build_clean(root: Path, frames: int) -> Path:
    """The fixture's clean Panda dataset: 6 episodes, train 0..3 / test 4..5, stats.json over train only."""
    write_panda_dataset(root, episodes=6, frames=frames, splits={"train": "0:4", "test": "4:6"})
    restrict_stats_to_episodes(root, [0, 1, 2, 3], ["observation.state", "observation.velocity", "action"])
    return root


def _clean_table(datasets: dict[str, Path], out_dir: Path, env: dict) -> None:
    """Findings at warning level or above per tool on each clean dataset: all of them are false."""
    runs = {name: _run_all(root, out_dir, 1, env) for name, root in datasets.items()}
    tools_run = [r.tool for r in next(iter(runs.values()))]
    print("\nfalse findings on clean data (warning or above; exit code in brackets)")
    print(f"{'tool':<30} " + " ".join(f"{name:>26}" for name in runs))
    for i, tool in enumerate(tools_run):
        cells = []
        for results in runs.values():
            r = results[i]
            cells.append(f"{len(r.findings)} [{r.exit_code}]" + ("" if r.unchanged else " CHANGED"))
        print(f"{tool:<30} " + " ".join(f"{c:>26}" for c in cells))
    for name, results in runs.items():
        ours = next(r for r in results if r.tool == "demogate-audit")
        for f in ours.findings:
            print(f"  demogate-audit on {name}: {f.text}")


def bytecode_note() -> str | None:
    """Why each demogate-audit run may compile its own source, a cost the peers (compiled wheels) never pay."""
    audit_dir = REPO / "demogate" / "audit"
    if not (sys.flags.dont_write_bytecode or os.environ.get("PYTHONDONTWRITEBYTECODE")) or any(
            (audit_dir / "__pycache__").glob("*.pyc")) or os.environ.get("PYTHONPYCACHEPREFIX"):
        return None
    sources = sorted(p for p in audit_dir.glob("*.py") if p.name != "hdf5.py")  # hdf5: HDF5 input only
    start = time.perf_counter()
    for source in sources:
        compile(source.read_text(), str(source), "exec")
    return (f"note: PYTHONDONTWRITEBYTECODE is set and {audit_dir.relative_to(REPO)} holds no compiled bytecode, so "
            f"every demogate-audit run above compiled its source ({len(sources)} modules, "
            f"{(time.perf_counter() - start) * 1e3:.0f} ms here); the peers run from compiled wheels. "
            "`python -m compileall -q demogate` once removes that cost.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=900, help="frames per episode (16 episodes, 30 fps)")
    parser.add_argument("--small-frames", type=int, default=300,
                        help="frames per episode of a second, smaller dataset: the difference between the two "
                             "runs gives each tool's frames/s without its start-up cost (0: skip)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per tool; the fastest counts")
    parser.add_argument("--keep", type=Path, help="build the large dataset here and keep it (default: a temp dir)")
    parser.add_argument("--clean", type=Path, action="append", default=[],
                        help="a clean LeRobot v3 dataset to count false findings on (copied first); repeatable")
    args = parser.parse_args(argv)
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               PYTHONPATH=str(REPO))
    with tempfile.TemporaryDirectory() as tmp:
        root = (args.keep or Path(tmp) / "dataset").resolve()
        out_dir = Path(tmp) / "reports"
        out_dir.mkdir()
        if root.exists():
            raise SystemExit(f"{root} exists: pass a new directory to --keep")
        small = None
        if args.small_frames:
            _, small_frames = _build(Path(tmp) / "small", args.small_frames)
            small = (small_frames, {r.tool: r.wall_s for r in _run_all(Path(tmp) / "small", out_dir, args.repeat,
                                                                         env)})
        defects, frames = _build(root, args.frames)
        results = _run_all(root, out_dir, args.repeat, env)
        marginal = {}
        if small:
            for r in results:
                extra = r.wall_s - small[1][r.tool]
                marginal[r.tool] = (frames - small[0]) / extra if extra > 0 else float("inf")
        peers = [r for r in results if not r.tool.startswith("demogate-audit")]
        fastest = min(peers, key=lambda r: r.wall_s) if peers else None
        fastest_marginal = max((marginal[r.tool] for r in peers), default=None) if marginal else None
        print()
        header = (f"{'tool':<30} {'defects found':>13} {'false':>6} {'side':>5} {'frames/s':>9} {'x fastest':>9} "
                  f"{'marginal frames/s':>17} {'x fastest':>9} {'exit':>5} {'unchanged':>9}")
        print(header)
        print("-" * len(header))
        detections = {}
        for r in results:
            found, false, side = score(r.findings, defects)
            detections[r.tool] = found
            ratio = f"{fastest.wall_s / r.wall_s:.2f}" if fastest else "n/a"
            m = marginal.get(r.tool)
            m_text = f"{m:>17.0f}" if m is not None else f"{'n/a':>17}"
            m_ratio = f"{m / fastest_marginal:>9.2f}" if m is not None and fastest_marginal else f"{'n/a':>9}"
            print(f"{r.tool:<30} {len(found):>6} of {len(defects):<4} {false:>6} {side:>5} "
                  f"{frames / r.wall_s:>9.0f} {ratio:>9} {m_text} {m_ratio} {r.exit_code:>5} {str(r.unchanged):>9}")
        print()
        names = [r.tool.split()[0] + (" -d" if "--decode" in r.tool else "") for r in results]
        print(f"{'defect (episode)':<34} " + " ".join(f"{n:>16}" for n in names))
        for d in defects:
            where = f"{d.name} ({d.episode if d.episode is not None else 'dataset'})"
            print(f"{where:<34} " + " ".join(f"{('found' if d.name in detections[r.tool] else '-'):>16}"
                                            for r in results))
        work = {name: json.loads((out_dir / f"{name}.json").read_text())["seconds"]
                for name in ("demogate-audit", "demogate-audit-decoded")}
        print(f"\ndemogate-audit's own timer (reading + checks, without interpreter start and imports): "
              f"{work['demogate-audit']:.2f} s, with --decode-video {work['demogate-audit-decoded']:.2f} s")
        note = bytecode_note()
        if note:
            print(note)
        if fastest:
            ours = results[0]
            print(f"fastest peer: {fastest.tool} ({fastest.wall_s:.2f} s); demogate-audit {ours.wall_s:.2f} s: "
                  f"{fastest.wall_s / ours.wall_s:.2f}x its frames/s")
        if small:
            print(f"marginal frames/s: ({frames} - {small[0]}) frames / (wall at {args.frames} - wall at "
                  f"{args.small_frames} frames per episode); wall = best of {args.repeat} whole-process runs")
        clean = {"fixture (6 episodes)": _build_clean(Path(tmp) / "clean", 300)}
        for i, source in enumerate(args.clean):
            if not (source / "meta/info.json").is_file():
                raise SystemExit(f"{source / 'meta/info.json'}: not found: --clean takes a LeRobot v3 dataset root")
            clean[f"{source.parent.name}/{source.name}"[-26:]] = shutil.copytree(source, Path(tmp) / f"clean_{i}")
        _clean_table(clean, out_dir, env)
        print("\nreproduce: bash benchmarks/peers/setup.sh && python benchmarks/audit_vs_peers.py "
              f"--frames {args.frames} --small-frames {args.small_frames} --repeat {args.repeat}"
              + "".join(f" --clean {c}" for c in args.clean))
        for r in results:
            print(f"  {r.tool}: {shlex.join(r.command)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
