"""``demogate-audit PATH``: audit a LeRobot v3 dataset (or a seed-001 HDF5 directory); the exit code gates CI.

Exit codes: 0 no finding at or above --fail-on, 1 findings at or above it, 2 unusable input (no such
directory, no readable meta/info.json, or an output path inside the audited dataset).
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
from pathlib import Path

from demogate.audit.findings import Severity
from demogate.audit.report import to_json, to_markdown
from demogate.audit.robot import ROBOT_NAMES, robot_limits
from demogate.audit.runner import audit, unusable_reason

EXIT_CLEAN, EXIT_FINDINGS, EXIT_UNUSABLE = 0, 1, 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="demogate-audit", description=__doc__.split("\n")[0])
    p.add_argument("path", type=Path, help="LeRobot v3 dataset root (holds meta/info.json), or a directory of "
                   "seed-001 HDF5 episodes")
    p.add_argument("--robot", choices=ROBOT_NAMES, help="robot model whose joint limits the state is checked "
                   "against (default: info.json robot_type when it names one of these)")
    p.add_argument("--json", type=Path, help="write the JSON report here (default: stdout)")
    p.add_argument("--md", type=Path, help="write the Markdown report here (default: stdout)")
    p.add_argument("--decode-video", action="store_true",
                   help="decode every video frame (default: demux packets only, enough for frame counts)")
    p.add_argument("--fail-on", default="error", choices=["error", "warning"],
                   help="lowest severity that makes the exit code 1")
    return p


def _inside(path: Path, root: Path) -> bool:
    return path.resolve().is_relative_to(root.resolve())


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    root: Path = args.path
    if not root.is_dir():
        print(f"demogate-audit: {root}: not a directory", file=sys.stderr)
        return EXIT_UNUSABLE
    for out in (args.json, args.md):
        if out is not None and _inside(out, root):
            print(f"demogate-audit: {out}: refusing to write a report inside the audited dataset {root}",
                  file=sys.stderr)
            return EXIT_UNUSABLE
    robot_name = args.robot
    if robot_name is None:
        from demogate.audit.dataset import INFO

        # Plain json, not demogate.io.read_json: that module imports pydantic (~0.1 s) for nothing here.
        try:
            declared = json.loads((root / INFO).read_text()).get("robot_type")
        except (OSError, ValueError, AttributeError):
            declared = None
        robot_name = declared if declared in ROBOT_NAMES else None
    report = audit(root, robot_limits(robot_name) if robot_name else None, decode_videos=args.decode_video)
    json_text, md_text = to_json(report), to_markdown(report)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json_text)
    else:
        sys.stdout.write(json_text)
    if args.md:
        args.md.parent.mkdir(parents=True, exist_ok=True)
        args.md.write_text(md_text)
    else:
        sys.stdout.write(md_text)
    reason = unusable_reason(report)
    if reason:
        print(f"demogate-audit: {reason}", file=sys.stderr)
        return EXIT_UNUSABLE
    worst = report.worst()
    return EXIT_FINDINGS if worst is not None and worst >= Severity.parse(args.fail_on) else EXIT_CLEAN


def run() -> None:
    """The command's entry point: main() with the arguments given, then exit with its code.

    Every object loaded so far goes to the collector's permanent generation first: the interpreter's final
    collections would otherwise walk all of numpy's and pyarrow's objects (~20 ms, a tenth of a run) just
    before the process ends and the system takes its memory back anyway.
    """
    gc.enable()  # ``python -m demogate.audit`` turns it off while the modules load
    code = main()
    gc.freeze()
    sys.exit(code)
