"""gate_a, interface contract: the action dictionary, clock map, calibration links and golden samples.

Golden raw samples go through the real processors (mapper frame/unit conversion,
rotation encodings, safety projection): units, sign and ordering (one small
positive input per axis moves only the expected base axis), saturation below, at
and beyond a joint limit with the expected rejection codes, and round trips.
A failing golden check rejects promotion: units or frames are unclear.

Before its verdicts count, the mapping replay is run on corrupted copies of one clean episode
(``demogate.validator_selftest``); a fixture it misses fails the gate (promotion rule).
Imported recordings get the checks their data support (``demogate.imported_qa``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from demogate.executor import ExecutorConfig, map_tasks
from demogate.gatekit import EpisodeResult, Findings, merge_episode_results, write_gate
from demogate.imported_qa import GATE_A_NOT_APPLICABLE, contract_findings, is_imported, not_applicable
from demogate.io import column_array, read_model, read_table
from demogate.mapping_replay import ik_consistency, replay_mapping
from demogate.parity import GOLDEN_VERSION, compare_to_dump, load_dump, run_processors
from demogate.qa_params import QAConfig
from demogate.raw_replay import first_deliveries
from demogate.rawstore import RawStore
from demogate.sim import mapper
from demogate.sim.kinematics import ForwardKinematics
from demogate.sim.safety import SafetyLimits, SafetyProjection
from demogate.stage import atomic_outputs, load_params, run_stage
from demogate.validate import contract_streams
from demogate.validator_selftest import Fixture, clean_episode, mid, record_selftest, run_selftest
from schemas.calibration import CalibrationRegistry
from schemas.common import StrictModel, Verdict
from schemas.config import RobotConfig

STORE = Path("data/raw_store")
REGISTRY = Path("data/calibration/registry.json")
REPORT = Path("reports/gates/gate_a.json")
SUMMARY = Path("summaries/gate_a.json")

# Frozen expectation of the device -> base correspondence table: device axis -> (base axis, sign).
DEVICE_TO_BASE = {0: (1, -1.0), 1: (0, 1.0), 2: (2, 1.0)}

OWNER_MATRIX = [
    {"boundary": "operator -> device", "owner": "human", "rate": "device_hz", "deadline": "1 device period",
     "violation": "hold input or release authority", "fields": "teleop.raw axes, buttons, clutch, mode, seq"},
    {"boundary": "device -> mapper", "owner": "teleop process", "rate": "control_hz", "deadline": "1 control period",
     "violation": "drop or mark stale", "fields": "action.mapped raw_seq, frame=base, unit=m/rad"},
    {"boundary": "mapper -> safety", "owner": "mapper", "rate": "control_hz", "deadline": "1 control period",
     "violation": "reject or bounded hold", "fields": "action.sent projection_delta, rejection_code"},
    {"boundary": "safety -> controller", "owner": "supervisor", "rate": "control_hz", "deadline": "deadline column",
     "violation": "safe hold or controlled stop", "fields": "action.sent deadline, t_ack, controller_mode"},
    {"boundary": "sensor -> recorder", "owner": "camera/driver", "rate": "camera_hz", "deadline": "max age (align)",
     "violation": "quality flag", "fields": "camera.* frame_index, exposure_s, clock_domain"},
    {"boundary": "controller -> robot", "owner": "simulator", "rate": "physics 500 Hz", "deadline": "controller clock",
     "violation": "watchdog event", "fields": "joint_state, safety_events"},
]


class GateAParams(StrictModel):
    robot: RobotConfig
    qa: QAConfig
    executor: ExecutorConfig


def golden_checks(robot: RobotConfig, findings: Findings) -> None:
    findings.check("units_mm_to_m", np.isclose(mapper.mm_to_m(1000.0), 1.0), "1000 mm -> 1 m")
    findings.check("units_deg_to_rad", np.isclose(mapper.deg_to_rad(180.0), np.pi), "180 deg -> pi rad")
    sign_ok = True
    for axis, (base_axis, sign) in DEVICE_TO_BASE.items():
        sample = np.zeros(6)
        sample[axis] = 1.0  # 1 mm
        out = mapper.device_to_base(sample)[:3]
        expected = np.zeros(3)
        expected[base_axis] = sign * 1e-3
        sign_ok &= bool(np.allclose(out, expected, atol=1e-12))
    findings.check("sign_and_ordering", sign_ok, "one +1 mm device input per axis moves only the expected base axis")
    x = np.array([3.0, -2.0, 5.0, 10.0, -20.0, 5.0])
    findings.check("round_trip_device", np.allclose(mapper.base_to_device(mapper.device_to_base(x)), x),
                   "device -> base -> device is the identity")
    q = np.array([0.9238795, 0.0, 0.3826834, 0.0])
    q_back = mapper.rot6d_to_quat(mapper.quat_to_rot6d(q))
    findings.check("round_trip_rot6d", np.allclose(np.abs(q_back @ q), 1.0, atol=1e-6), "quat -> 6D -> quat")
    fk = ForwardKinematics(robot.name)
    limits = SafetyLimits(workspace_min_m=(-2.0, -2.0, -2.0), workspace_max_m=(2.0, 2.0, 2.0),
                          force_limit_n=robot.safety.force_limit_n)
    proj = SafetyProjection(fk, limits)
    hi = proj.q_hi
    home = np.clip(np.asarray(fk.robot.home_qpos, float), proj.q_lo, proj.q_hi)
    cases = []
    for label, offset, expected in (("below", -0.01, "none"), ("at", 0.0, "none"), ("beyond", 0.2, "joint_limit")):
        start = home.copy()
        start[0] = hi[0] - 0.01 if label != "beyond" else hi[0]
        proj.reset(start)
        proposal = start.copy()
        proposal[0] = hi[0] + offset if label != "below" else start[0] + offset
        result = proj.project(proposal)
        ok = result.rejection_code == expected and result.sent[0] <= hi[0] + 1e-12
        cases.append(ok)
        findings.check(f"saturation_{label}", ok, f"joint 0 {label} its limit -> {expected}",
                       code=result.rejection_code, delta=float(result.projection_delta[0]))


def parity_checks(robot: RobotConfig, findings: Findings, processors=None, dump_file: Path | None = None) -> dict:
    """Element-wise positional parity of every processor against the frozen dump of this robot.

    ``processors`` replaces the production table (tests feed a processor with a permuted output order).
    Returns the log entry of this comparison: versions and per-processor result.
    """
    dump = load_dump(robot.name, dump_file)
    current = run_processors(robot.name, processors)
    log = {"golden_version": dump["golden_version"], "dump_mapper_version": dump["mapper_version"],
           "mapper_version": mapper.MAPPER_VERSION, "robot": robot.name, "results": {}}
    for name, result in compare_to_dump(dump, current).items():
        findings.check(f"parity.{name}", result.passed, result.detail, max_abs_error=result.max_abs_error,
                       first_mismatch=str(result.first_mismatch) if result.first_mismatch else "none")
        log["results"][name] = {"passed": result.passed, "max_abs_error": result.max_abs_error,
                                "first_mismatch": list(result.first_mismatch) if result.first_mismatch else None}
    return log


def mapping_checks(store: RawStore, uuid: str, record, fk: ForwardKinematics, mapper_: "mapper.Mapper",
                   qa: QAConfig, findings: Findings) -> dict:
    """This episode's device samples replayed through the mapper, and its IK solutions through FK."""
    def load(stream, cols):
        path = store.path(uuid, record.stream(stream).file)
        table = read_table(path)
        return first_deliveries({c: column_array(table, c, path) for c in cols})

    device = load("teleop.raw", ("seq", "axes", "buttons", "clutch", "mode", "tracking_confidence"))
    mapped = load("action.mapped", ("seq", "t_event", "raw_seq", "tcp_pos", "tcp_quat", "joint_target",
                                    "gripper_target"))
    sent = load("action.sent", ("mapped_seq", "owner", "seq"))
    owner_of = dict(zip(sent["mapped_seq"].tolist(), sent["owner"].tolist()))
    owner = np.array([owner_of.get(int(s), "unsent") for s in mapped["seq"]], dtype=object)
    if record.mapper_version != mapper.MAPPER_VERSION:
        findings.flag(uuid, Verdict.QUARANTINE, "mapper_version_unknown",
                      f"recorded with {record.mapper_version}; this build replays {mapper.MAPPER_VERSION}")
        return {"episode": uuid[:8], "mapper": record.mapper_version, "replayed": False}
    mapper_.device_dt = 1.0 / record.stream("teleop.raw").nominal_rate_hz
    replay = replay_mapping(mapper_, device, mapped, owner, qa.mapping_replay_settle_s,
                            qa.mapping_replay_tol_mm * 1e-3, np.deg2rad(qa.mapping_replay_tol_deg), 1e-6)
    if not replay.passed(qa.mapping_replay_tol_mm * 1e-3, np.deg2rad(qa.mapping_replay_tol_deg), 1e-6):
        findings.flag(uuid, Verdict.REJECT, "mapping_mismatch",
                      f"teleop.raw replayed through {mapper.MAPPER_VERSION} departs from action.mapped from row "
                      f"{replay.first_bad_row}: {replay.max_position_error_m * 1e3:.3f} mm, "
                      f"{np.rad2deg(replay.max_rotation_error_rad):.3f} deg, gripper {replay.max_gripper_error:.3f}")
    ik = ik_consistency(fk, mapped, owner, qa.ik_consistency_tol_mm * 1e-3, np.deg2rad(qa.ik_consistency_tol_deg))
    if ik.first_bad_row is not None:
        findings.flag(uuid, Verdict.REJECT, "ik_target_mismatch",
                      f"FK of action.mapped.joint_target departs from its tcp target from row {ik.first_bad_row}: "
                      f"{ik.max_position_error_m * 1e3:.2f} mm, {np.rad2deg(ik.max_rotation_error_rad):.2f} deg")
    return {"episode": uuid[:8], "rows replayed": replay.rows_compared,
            "replay max mm": round(replay.max_position_error_m * 1e3, 6),
            "replay max deg": round(float(np.rad2deg(replay.max_rotation_error_rad)), 6),
            "IK max mm": round(ik.max_position_error_m * 1e3, 3),
            "IK max deg": round(float(np.rad2deg(ik.max_rotation_error_rad)), 3)}


# Corrupted fixtures of a clean episode the mapping replay must fail (demogate.validator_selftest).
MAPPING_FIXTURES = [
    Fixture("sign_flip", "teleop.raw", "mapping_mismatch",
            lambda d: {"kind": "sign_flip", "field": "axes", "channel": 1} | mid(d)),
    # The arm points down at 45 deg yaw, q ~ (0, .707, .707, 0): swapping y and z changes the target.
    Fixture("channel_permutation", "action.mapped", "ik_target_mismatch",
            lambda d: {"kind": "channel_permutation", "field": "tcp_quat", "channels": [0, 1, 3, 2]}),
]


def gate_a_episode(store_root: Path, uuid: str, robot: RobotConfig, qa: QAConfig, linked: dict[str, str],
                   epochs: set[str]) -> EpisodeResult:
    """One episode, as an executor task: its dictionary, mapping replay, clocks and calibration link."""
    store = RawStore(store_root)
    record = store.record(uuid)
    findings = Findings([uuid])
    rows = {}
    imported = is_imported(record)
    if imported:
        # A foreign recording: its own dictionary, as far as the source states it (demogate.imported_qa).
        contract_findings(record, findings)
    else:
        fk = ForwardKinematics(robot.name)  # cheap after a process's first: build_cell caches the model
        rows["mapping_replay"] = [mapping_checks(store, uuid, record, fk, mapper.Mapper(fk.cell), qa, findings)]
        expected = contract_streams(record)
        for spec in record.streams:
            if spec.columns != expected[spec.name].columns or spec.clock_domain != expected[spec.name].clock_domain:
                findings.flag(uuid, Verdict.REJECT, "units_or_frames_unclear",
                              f"{spec.name} declares a dictionary that differs from the contract")
    for clock in record.clock_domains:
        if clock.offset_uncertainty_s is not None and clock.offset_uncertainty_s * 1e3 > qa.max_clock_uncertainty_ms:
            findings.flag(uuid, Verdict.QUARANTINE, "clock_uncertainty",
                          f"{clock.name}: {clock.offset_uncertainty_s * 1e3:.2f} ms")
    if not linked or any(e not in epochs for e in linked.values()):
        findings.flag(uuid, Verdict.REJECT, "no_calibration_epoch", "episode has no valid calibration-epoch link")
    return EpisodeResult(findings, imported=imported, rows=rows)


def action_dictionary(store: RawStore) -> list[dict]:
    """The dictionary of the first episode that declares streams."""
    for uuid in store.episode_uuids:
        record = store.record(uuid)
        dictionary = [{"stream": s.name, "column": c, "unit": col.unit, "frame": col.frame or "", "width": col.width,
                       "clock": s.clock_domain} for s in record.streams for c, col in s.columns.items()]
        if dictionary:
            return dictionary
    return []


def gate_a(store_root: Path, registry_file: Path, robot: RobotConfig, qa: QAConfig,
           executor: ExecutorConfig | None = None):
    store = RawStore(store_root)
    registry = read_model(registry_file, CalibrationRegistry)
    epochs = registry.epoch_ids()
    links = {link.episode_uuid: link.epochs for link in registry.links}
    findings = Findings(store.episode_uuids)
    tasks = [(Path(store_root), uuid, robot, qa, links.get(uuid, {}), epochs) for uuid in store.episode_uuids]
    results = map_tasks(gate_a_episode, tasks, executor or ExecutorConfig(kind="process", workers=1), stage="gate_a",
                        labels=store.episode_uuids)
    mapping_rows = merge_episode_results(findings, results, ("mapping_replay",))["mapping_replay"]
    imported = any(r.imported for r in results)
    native = [u for u, r in zip(store.episode_uuids, results) if not r.imported]
    first_record = store.record(store.episode_uuids[0]) if store.episode_uuids else None
    dictionary = action_dictionary(store)
    fk = ForwardKinematics(robot.name)
    replayer = mapper.Mapper(fk.cell)
    clean = clean_episode(findings, native, MAPPING_FIXTURES)
    if clean is not None:
        def replay(view, uuid, found):
            mapping_checks(view, uuid, view.record(uuid), fk, replayer, qa, found)

        selftest, clean_codes = run_selftest(store, clean, MAPPING_FIXTURES, replay)
        record_selftest(findings, selftest, clean_codes, clean)
    elif native:
        findings.check("validator_selftest", False, "no clean episode to build corrupted fixtures from", blocking=True)
    golden_checks(robot, findings)
    parity_log = parity_checks(robot, findings)
    clock_map = [{"domain": c.name, "offset_s": c.offset_s, "uncertainty_s": c.offset_uncertainty_s,
                  "source": c.source, "streams": [s.name for s in first_record.streams if s.clock_domain == c.name]}
                 for c in first_record.clock_domains] if first_record else []
    return findings.report("A", f"Interface contract ({GOLDEN_VERSION})",
                           {"owner_rate_deadline_failure": OWNER_MATRIX, "action_dictionary": dictionary,
                            "clock_domain_map": clock_map, "golden_parity_log": [parity_log],
                            "mapping_replay": mapping_rows},
                           must_pass=True, not_applicable=not_applicable(GATE_A_NOT_APPLICABLE) if imported else [])


def main() -> None:
    params = load_params(GateAParams)
    with atomic_outputs(REPORT, SUMMARY) as (report_path, summary):
        report = gate_a(STORE, REGISTRY, params.robot, params.qa, params.executor)
        write_gate(report, report_path, summary)
    if not report.passed:
        print(f"gate_a: promotion rejected: {[c.name for c in report.checks if not c.passed]}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    run_stage("gate_a", main)
