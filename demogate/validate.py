"""Validation of raw episodes, split into structure (refused) and values (recorded).

A *structural* defect means the episode cannot be read as what it claims to be: an unreadable or
truncated file, a column missing or extra, a wrong dtype or width, a dictionary that differs from
the contract, lengths that disagree, a truncated video. Those raise :class:`InputError` naming the
file and field, and ingest stops before touching anything.

A *value* defect sits inside a structurally valid episode: a value outside the dictionary's
physical range, a NaN where the column gives NaN no meaning, a sequence that goes backwards, a stuck
clock, too few camera frames, an unknown enum value, a missing camera. Raw is raw, so such an episode
is still stored; each defect becomes an :class:`~schemas.rawstore.IngestFinding` for the gates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from demogate.errors import InputError
from demogate.io import column_array, read_table
from demogate.rawstore import read_episode_record
from demogate.video import probe_video
from schemas.common import Verdict, worst_verdict
from schemas.imported import ImportedEpisodeRecord
from schemas.raw import TIME_COLUMNS, ColumnSpec, EpisodeRecord, StreamSpec
from schemas.rawstore import FINDING_VERDICT, IngestFinding
from schemas.streams import expected_streams

ARROW_KIND = {"float64": "f", "int64": "i", "bool": "b", "string": "O"}
TIME_COLUMN_DTYPES = {"seq": "int64", "t_event": "float64", "t_arrival": "float64", "clock_domain": "string"}
# Which stream declares the nominal rate of each rate key of the stream dictionary.
RATE_STREAMS = {"device": "teleop.raw", "control": "action.sent", "joint_state": "joint_state",
                "gripper": "gripper_state", "force": "force", "camera": "camera.wrist"}
_UNIT_RATES = {key: 1.0 for key in RATE_STREAMS}
DEFAULT_MAX_SEQ_GAP_FRACTION = 0.5


@dataclass
class EpisodeCheck:
    """What ingest learns from one structurally valid episode."""

    record: EpisodeRecord
    samples: dict[str, int] = field(default_factory=dict)  # stream -> rows, present streams only
    frames: dict[str, int] = field(default_factory=dict)   # camera -> video frames, present cameras only
    missing_streams: list[str] = field(default_factory=list)
    findings: list[IngestFinding] = field(default_factory=list)

    @property
    def verdict(self) -> Verdict:
        return worst_verdict([f.verdict for f in self.findings])


class _Findings:
    """Collects the value findings of one stream file."""

    def __init__(self, stream: str, file: Path, out: list[IngestFinding]):
        self.stream, self.file, self.out = stream, file, out

    def rows(self, code: str, field: str | None, bad: np.ndarray, message: str) -> None:
        """Record ``code`` if any row of the boolean mask ``bad`` is set."""
        rows = np.flatnonzero(bad)
        if rows.size:
            self.out.append(IngestFinding(code=code, stream=self.stream, field=field, file=self.file.name,
                                          rows=int(rows.size), first_row=int(rows[0]),
                                          message=f"{message} ({rows.size} row(s), first at row {rows[0]})",
                                          verdict=FINDING_VERDICT[code]))

    def whole_file(self, code: str, field: str | None, message: str, file: str | None = None) -> None:
        self.out.append(IngestFinding(code=code, stream=self.stream, field=field, file=file or self.file.name,
                                      rows=0, first_row=None, message=message, verdict=FINDING_VERDICT[code]))


# ------------------------------------------------------------------------------------------------
# Structure: raise
# ------------------------------------------------------------------------------------------------


def _typed_column(file: Path, table: pa.Table, name: str, dtype: str, width: int) -> np.ndarray:
    values = column_array(table, name, file)
    got_width = values.shape[1] if values.ndim == 2 else 1
    if got_width != width:
        raise InputError(file, f"width {got_width}, contract says {width}", field=name)
    kind = values.dtype.kind if values.dtype != object else "O"
    if kind != ARROW_KIND[dtype] and not (dtype == "int64" and kind == "u"):
        raise InputError(file, f"dtype {table.schema.field(name).type}, contract says {dtype}", field=name)
    if dtype == "string" and any(not isinstance(v, str) for v in values):
        raise InputError(file, "null in a string column", field=name)
    return values


def _check_declared_dictionary(file: Path, spec: StreamSpec, expected: StreamSpec) -> None:
    """The episode's stream dictionary must be the contract's: a declared unit change is a broken contract."""
    if spec.model_dump() == expected.model_dump():
        return
    for key, col in expected.columns.items():
        got = spec.columns.get(key)
        if got is None:
            raise InputError(file, "column missing from the episode's stream dictionary", field=key)
        if got != col:
            diff = [k for k in ColumnSpec.model_fields if getattr(got, k) != getattr(col, k)]
            raise InputError(file, f"declared {diff[0]}={getattr(got, diff[0])!r}, "
                                   f"contract says {getattr(col, diff[0])!r}", field=f"{key}.{diff[0]}")
    extra = sorted(set(spec.columns) - set(expected.columns))
    if extra:
        raise InputError(file, "column declared in the episode but not in the contract", field=extra[0])
    if spec.clock_domain != expected.clock_domain:
        raise InputError(file, f"clock domain {spec.clock_domain!r}, contract says {expected.clock_domain!r}",
                         field="clock_domain")


def _read_stream_table(file: Path, spec: StreamSpec, time_columns: list[str]) -> dict[str, np.ndarray]:
    """Read a stream table and check its structure; return its typed columns."""
    try:
        table = read_table(file)
    except InputError as exc:
        # A truncated or foreign file has no readable column to name: name the stream that points at it.
        raise InputError(file, str(exc).removeprefix(f"{file}: "), field=f"streams.{spec.name}") from exc
    expected = list(time_columns) + list(spec.columns)
    for name in expected:
        if name not in table.column_names:
            what = "time column" if name in TIME_COLUMNS else "column"
            raise InputError(file, f"{what} missing", field=name)
    extra = [c for c in table.column_names if c not in expected]
    if extra:
        raise InputError(file, "column not in the stream dictionary", field=extra[0])
    if table.num_rows == 0:
        raise InputError(file, "stream has no samples", field=time_columns[0])
    cols = {name: _typed_column(file, table, name, TIME_COLUMN_DTYPES[name], 1) for name in time_columns}
    for name, col in spec.columns.items():
        cols[name] = _typed_column(file, table, name, col.dtype, col.width)
    domains = set(cols["clock_domain"].tolist())
    if domains != {spec.clock_domain}:
        raise InputError(file, f"rows stamped in {sorted(domains)}, stream declares {spec.clock_domain!r}",
                         field="clock_domain")
    return cols


# ------------------------------------------------------------------------------------------------
# Values: record
# ------------------------------------------------------------------------------------------------


def _check_time_values(cols: dict, found: _Findings) -> None:
    t_event = cols["t_event"].astype(np.float64)
    for name in ("t_event", "t_arrival"):
        if name in cols:
            found.rows("time_non_finite", name, ~np.isfinite(cols[name].astype(np.float64)), "non-finite timestamp")
    finite_pair = np.isfinite(t_event[1:]) & np.isfinite(t_event[:-1])
    dt = np.diff(t_event)
    if "seq" in cols:
        seq = cols["seq"].astype(np.int64)
        dseq = np.diff(seq)
        found.rows("seq_decreasing", "seq", np.r_[False, dseq < 0], "sequence number lower than its predecessor")
        # A repeated sequence number is a duplicate delivery (kept in raw, counted by gate B) only if it
        # repeats the same event; a different event under an old number is a defect of the record.
        found.rows("seq_reused", "seq", np.r_[False, (dseq == 0) & (dt != 0) & finite_pair],
                   "sequence number repeated with another event time")
        advanced = dseq > 0
    else:
        advanced = np.ones(len(dt), bool)  # no sequence numbers: every row is a new sample
    new = advanced & finite_pair
    found.rows("event_time_repeated", "t_event", np.r_[False, new & (dt == 0)],
               "new sample stamped with its predecessor's event time (stuck clock)")
    found.rows("event_time_decreasing", "t_event", np.r_[False, new & (dt < 0)],
               "new sample stamped before its predecessor (clock stepped back)")


def _check_column_values(name: str, spec: ColumnSpec, values: np.ndarray, found: _Findings) -> None:
    if spec.dtype == "float64":
        flat = values.reshape(len(values), -1)
        bad = np.isinf(flat) if spec.nan_means else ~np.isfinite(flat)
        found.rows("non_finite", name, bad.any(axis=1),
                   "infinite value" if spec.nan_means else "NaN/Inf where the dictionary gives NaN no meaning")
    if spec.range is not None and spec.dtype in ("float64", "int64"):
        lo, hi = spec.range
        flat = values.reshape(len(values), -1).astype(np.float64)
        # Non-finite values are reported once, as non_finite; the range speaks of finite ones.
        with np.errstate(invalid="ignore"):
            out = np.any(np.isfinite(flat) & ((flat < lo) | (flat > hi)), axis=1)
        if out.any():
            finite = flat[np.isfinite(flat)]
            found.rows("value_out_of_range", name, out,
                       f"value outside physical range [{lo:g}, {hi:g}] {spec.unit} (min {finite.min():.4g}, "
                       f"max {finite.max():.4g}): unit or frame defect")
    if spec.enum is not None:
        unknown = ~np.isin(values.astype(str), spec.enum)
        if unknown.any():
            names = sorted(set(values[unknown].tolist()))[:3]
            found.rows("unknown_enum_value", name, unknown, f"unknown enum value(s) {names}")


def check_stream(file: Path, spec: StreamSpec, expected: StreamSpec | None, time_columns: list[str],
                 findings: list[IngestFinding]) -> int:
    """Check one stream table: structure raises, value defects are appended; return its row count."""
    if expected is not None:
        _check_declared_dictionary(file, spec, expected)
    cols = _read_stream_table(file, spec, time_columns)
    found = _Findings(spec.name, file, findings)
    _check_time_values(cols, found)
    for name, col in spec.columns.items():
        _check_column_values(name, col, cols[name], found)
    return len(cols["t_event"])


# ------------------------------------------------------------------------------------------------
# Episodes
# ------------------------------------------------------------------------------------------------


def contract_streams(record: EpisodeRecord) -> dict[str, StreamSpec]:
    """The stream dictionary this native episode must follow, at the nominal rates it declares."""
    rates = {key: record.stream(name).nominal_rate_hz for key, name in RATE_STREAMS.items()}
    return {s.name: s for s in expected_streams(record.joint_names, rates)}


def _native_contract(episode_dir: Path, record: EpisodeRecord) -> dict[str, StreamSpec]:
    record_file = episode_dir / "episode.json"
    if len(record.joint_names) != record.dof:
        raise InputError(record_file, f"{len(record.joint_names)} joint names for dof {record.dof}",
                         field="joint_names")
    declared = {s.name for s in record.streams}
    contract = {s.name for s in expected_streams(record.joint_names, _UNIT_RATES)}
    if contract - declared:
        raise InputError(record_file, f"stream(s) {sorted(contract - declared)} missing", field="streams")
    if declared - contract:
        raise InputError(record_file, f"undeclared stream(s) {sorted(declared - contract)}", field="streams")
    return contract_streams(record)


def inspect_episode(episode_dir: Path,
                    max_seq_gap_fraction: float = DEFAULT_MAX_SEQ_GAP_FRACTION) -> EpisodeCheck:
    """Validate a raw episode directory: raise on a structural defect, return the value findings."""
    record_file = episode_dir / "episode.json"
    record = read_episode_record(record_file)
    imported = isinstance(record, ImportedEpisodeRecord)
    # An imported episode follows the dictionary its importer built from the source; a native one the contract.
    contract = None if imported else _native_contract(episode_dir, record)
    time_columns = list(record.time_columns) if imported else list(TIME_COLUMNS)
    names = [s.name for s in record.streams]
    if len(set(names)) != len(names):
        raise InputError(record_file, "a stream is declared twice", field="streams")
    domains = {d.name for d in record.clock_domains}
    camera_streams = {c.stream: c for c in record.cameras}
    for camera in record.cameras:
        if camera.stream not in names:
            raise InputError(record_file, f"camera {camera.name} indexes undeclared stream {camera.stream}",
                             field=f"cameras.{camera.name}.stream")
    check = EpisodeCheck(record=record)
    for spec in record.streams:
        if spec.clock_domain not in domains:
            raise InputError(record_file, f"stream {spec.name} uses unknown clock domain {spec.clock_domain!r}",
                             field="clock_domains")
        file = episode_dir / spec.file
        camera = camera_streams.get(spec.name)
        if camera is not None and not (file.is_file() and (episode_dir / camera.video_file).is_file()):
            # A missing camera is a missing modality, not a broken file: the episode stays usable
            # by experiments that do not need this camera.
            absent = [n for n in (spec.file, camera.video_file) if not (episode_dir / n).is_file()]
            _Findings(spec.name, file, check.findings).whole_file(
                "missing_modality", None, f"camera {camera.name}: {', '.join(absent)} absent", file=absent[0])
            if not file.is_file():
                check.missing_streams.append(spec.name)
                continue
        check.samples[spec.name] = check_stream(file, spec, contract[spec.name] if contract else None,
                                                time_columns, check.findings)
    for camera in record.cameras:
        if camera.stream in check.missing_streams or not (episode_dir / camera.video_file).is_file():
            continue
        check.frames[camera.name] = _check_video(episode_dir, record, camera, check.samples[camera.stream])
        expected = record.stream(camera.stream).nominal_rate_hz * (record.t_end - record.t_start)
        rows = check.samples[camera.stream]
        if rows < (1.0 - max_seq_gap_fraction) * expected:
            spec = record.stream(camera.stream)
            _Findings(spec.name, episode_dir / spec.file, check.findings).whole_file(
                "too_few_frames", "seq", f"{rows} frames for {expected:.0f} expected at "
                                         f"{spec.nominal_rate_hz:g} Hz over the episode")
    return check


def _check_video(episode_dir: Path, record: EpisodeRecord, camera, rows: int) -> int:
    video = episode_dir / camera.video_file
    field_name = f"cameras.{camera.name}.video_file"
    try:
        n_frames, width, height, _fps = probe_video(video)
    except InputError as exc:
        raise InputError(video, str(exc), field=field_name) from exc
    if (width, height) != (camera.width, camera.height):
        raise InputError(video, f"{width}x{height}, record says {camera.width}x{camera.height}",
                         field=f"cameras.{camera.name}")
    if n_frames != rows:
        raise InputError(video, f"{n_frames} decoded frames, {camera.stream} has {rows} rows (truncated video?)",
                         field=field_name)
    return n_frames


def validate_episode(episode_dir: Path) -> tuple[EpisodeRecord, dict[str, int], dict[str, int]]:
    """Strict form: an episode validates only if it has neither structural nor value defects.

    Returns the record, stream row counts and video frame counts; the first finding is raised as an
    InputError. Ingest uses :func:`inspect_episode`, which stores value-defective episodes.
    """
    check = inspect_episode(episode_dir)
    if check.findings:
        first = check.findings[0]
        raise InputError(episode_dir / first.file, f"{first.code}: {first.message}", field=first.field)
    return check.record, check.samples, check.frames
