"""``demogate-release``: approve a release candidate by role, publish it as an immutable version, derive new ones.

Run from the project root. Exit codes: 0 done, 2 refused (bad input, missing or stale approvals, an
existing version); a refusal changes nothing.

    demogate-release status  [--candidate data/release]
    demogate-release approve --role ml_owner --who dana [--candidate data/release] [--note TEXT]
    demogate-release publish [--candidate data/release]
    demogate-release derive  --parent 1.0.0 --version 1.1.0 --transform calibration_correction --correction FILE
    demogate-release list    [--verify]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from demogate.errors import InputError
from demogate.release.approvals import approval_status, record_approval
from demogate.release.store import CANDIDATES_DIR, DEFAULT_STORE, ReleaseStore, load_candidate, require_gate_e
from demogate.stage import PARAMS_FILE, force_rmtree, progress, read_params
from schemas.release_store import ROLES, TRANSFORMS

EXIT_OK, EXIT_REFUSED = 0, 2
DEFAULT_CANDIDATE = Path("data/release")
RAW_STORE = Path("data/raw_store")
REGISTRY = Path("data/calibration/registry.json")
ALIGNED = Path("data/aligned")


def command_line(argv: list[str]) -> str:
    return shlex.join(["demogate-release", *argv])


def default_store() -> Path:
    """``convert.release_store`` of params.yaml where there is one, so convert and this tool agree."""
    if Path(PARAMS_FILE).is_file():
        store = read_params().get("convert", {}).get("release_store")
        if store:
            return Path(store)
    return DEFAULT_STORE


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="demogate-release", description=__doc__.split("\n")[0])
    p.add_argument("--store", type=Path, help="release store (default: convert.release_store of params.yaml, "
                                              "else releases/)")
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("status", "approve", "publish"):
        s = sub.add_parser(name)
        s.add_argument("--candidate", type=Path, default=DEFAULT_CANDIDATE,
                       help="candidate directory: data/release (convert) or <store>/.candidates/<version> (derive)")
        if name == "status":
            s.add_argument("--json", action="store_true")
    approve = sub.choices["approve"]
    approve.add_argument("--role", required=True, choices=ROLES)
    approve.add_argument("--who", required=True, help="the approver's id")
    approve.add_argument("--note")
    derive = sub.add_parser("derive")
    derive.add_argument("--parent", required=True)
    derive.add_argument("--version", required=True)
    derive.add_argument("--transform", required=True, choices=TRANSFORMS)
    derive.add_argument("--correction", required=True, type=Path, help="calibration correction JSON "
                                                                       "(schemas.release_store.CalibrationCorrection)")
    derive.add_argument("--registry", type=Path, default=REGISTRY)
    derive.add_argument("--raw-store", type=Path, default=RAW_STORE)
    derive.add_argument("--aligned", type=Path, default=ALIGNED, help="aligned episodes gate E compares the derived "
                                                                      "candidate with")
    lst = sub.add_parser("list")
    lst.add_argument("--verify", action="store_true", help="re-hash every file of every version")
    return p


def gate_e_problem(candidate) -> str | None:
    try:
        require_gate_e(candidate)
    except InputError as exc:
        return str(exc)
    return None


def _status(store: ReleaseStore, args) -> int:
    candidate = load_candidate(args.candidate)
    status = approval_status(store, candidate)
    gate_problem = gate_e_problem(candidate)
    blockers = status.blockers() + ([gate_problem] if gate_problem else [])
    if args.json:
        print(json.dumps({
            "version": status.version, "manifest_sha256": status.manifest_sha256, "missing": status.missing,
            "current": {r: [a.approver for a in v] for r, v in status.current.items()},
            "stale": {r: [a.manifest_sha256 for a in v] for r, v in status.stale.items()},
            "blockers": blockers}, indent=2))
        return EXIT_OK
    print(f"candidate {args.candidate}: version {status.version}, manifest {status.manifest_sha256}")
    for role in ROLES:
        current = status.current.get(role, [])
        stale = status.stale.get(role, [])
        state = ", ".join(f"{a.approver} at {a.approved_at}" for a in current) or "missing"
        extra = f" (stale: {', '.join(f'{a.approver} for {a.manifest_sha256[:12]}' for a in stale)})" if stale else ""
        print(f"  {role:18s} {state}{extra}")
    print(f"  {'gate E':18s} {gate_problem or f'passed ({candidate.gate_e_report})'}")
    print("ready to publish" if not blockers else "not ready: " + "; ".join(blockers))
    return EXIT_OK


def _publish(store: ReleaseStore, args, argv: list[str]) -> int:
    candidate = load_candidate(args.candidate)
    status = approval_status(store, candidate)
    if store.is_published(candidate.version):
        raise InputError(store.version_dir(candidate.version), f"version {candidate.version} is already published; "
                         "a published version is never written again: bump convert.version", field="version")
    blockers = status.blockers()
    gate_problem = gate_e_problem(candidate)
    if blockers:
        raise InputError(store.pending_dir(candidate.version), f"version {candidate.version} cannot be published: "
                         + "; ".join(blockers + ([gate_problem] if gate_problem else [])), field="approvals")
    require_gate_e(candidate)
    target = store.publish(candidate, status.current_records(), command_line(argv),
                           progress=lambda i, n, what: progress("publish", i, n, what))
    force_rmtree(store.pending_dir(candidate.version))
    if candidate.root.resolve().parent == (store.root / CANDIDATES_DIR).resolve():
        force_rmtree(candidate.root)  # a derived candidate is consumed by its publication
    print(f"published {candidate.version} at {target}")
    return EXIT_OK


def _list(store: ReleaseStore, args) -> int:
    problems = 0
    for entry in store.index().releases:
        how = f"derived by {entry.transform}" if entry.transform else "built by convert"
        print(f"{entry.version:12s} parent {entry.parent_version or '-':10s} manifest {entry.manifest_sha256[:12]} "
              f"published {entry.published_at} {how}")
        if args.verify:
            for problem in store.verify(entry.version):
                problems += 1
                print(f"  {entry.version}: {problem}")
    return EXIT_OK if not problems else EXIT_REFUSED


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    try:
        store = ReleaseStore(args.store or default_store())
        if args.command == "status":
            return _status(store, args)
        if args.command == "approve":
            path, record = record_approval(store, load_candidate(args.candidate), args.role, args.who,
                                           command_line(argv), args.note)
            print(f"approved {record.version} ({record.manifest_sha256[:12]}) as {record.role} by {record.approver}: "
                  f"{path}")
            return EXIT_OK
        if args.command == "publish":
            return _publish(store, args, argv)
        if args.command == "derive":
            # Imported here: the image and table stack it needs would slow every other command.
            from demogate.rawstore import RawStore
            from demogate.release.derive import derive_calibration_correction

            target = derive_calibration_correction(store, RawStore(args.raw_store), args.registry, args.aligned,
                                                   args.parent, args.version, args.correction, command_line(argv))
            print(f"derived candidate {args.version} at {target}: approve it with --candidate {target}")
            return EXIT_OK
        return _list(store, args)
    except InputError as exc:
        print(f"demogate-release: error: {exc}", file=sys.stderr)
        return EXIT_REFUSED
