"""The immutable, content-addressed raw store written by ingest.

Ingest refuses a session whose *structure* is broken (see ``demogate.validate``) but stores every
structurally valid episode, value defects included: raw is raw. What it found wrong with the values
travels with the episode as machine-readable :class:`IngestFinding` entries and an ingest verdict,
which the gates read; downstream stages still see every episode.
"""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import Field, model_validator

from schemas.common import Provenance, StrictModel, Verdict, worst_verdict
from schemas.gates import Reason
from schemas.imported import NotApplicable

RAW_STORE_SCHEMA = "demogate.raw_store/2"

FindingCode = Literal[
    "value_out_of_range",      # a value outside the dictionary's physical range: unit or frame defect
    "non_finite",              # NaN/Inf in a column whose dictionary entry gives NaN no meaning
    "unknown_enum_value",      # a string outside the column's enum
    "time_non_finite",         # NaN/Inf in t_event or t_arrival
    "seq_decreasing",          # a sequence number lower than its predecessor
    "seq_reused",              # a sequence number repeated with another event time (not a duplicate delivery)
    "event_time_repeated",     # a new sample stamped with its predecessor's event time (stuck clock)
    "event_time_decreasing",   # a new sample stamped before its predecessor (clock stepped back)
    "too_few_frames",          # a camera far below its nominal rate over the episode
    "missing_modality",        # a declared camera whose table and/or video is absent
]

# What a finding alone does to the episode: a missing camera leaves the episode usable by experiments
# that do not need that camera (MISSION: conditional); every value defect excludes it until resolved.
FINDING_VERDICT: dict[str, Verdict] = {code: Verdict.QUARANTINE for code in get_args(FindingCode)}
FINDING_VERDICT["missing_modality"] = Verdict.CONDITIONAL


class IngestFinding(StrictModel):
    code: FindingCode
    stream: str
    field: str | None = Field(description="column, or None for a file-level finding")
    file: str = Field(description="file name inside the episode")
    rows: int = Field(ge=0, description="rows affected; 0 for a file-level finding")
    first_row: int | None = Field(ge=0, description="first affected table row; None for a file-level finding")
    message: str
    verdict: Verdict = Field(description="what this finding alone implies for the episode")


class StoredEpisode(StrictModel):
    episode_uuid: str
    block_id: str
    provenance: Provenance = Field(description="native (recorded here) or converted (imported)")
    files: dict[str, str] = Field(description="file name in the episode -> sha256 of its content")
    frames: dict[str, int] = Field(description="camera -> decoded video frames (present cameras only)")
    samples: dict[str, int] = Field(description="stream -> rows (present streams only)")
    missing_streams: list[str] = Field(description="streams the record declares whose table is absent")
    findings: list[IngestFinding]
    verdict: Verdict = Field(description="ingest verdict: the worst verdict of the findings")
    reasons: list[Reason] = Field(description="one per finding of a non-pass verdict: code + where + what")

    @model_validator(mode="after")
    def _verdict_follows_findings(self) -> "StoredEpisode":
        expected = worst_verdict([f.verdict for f in self.findings])
        if self.verdict != expected:
            raise ValueError(f"episode {self.episode_uuid}: verdict {self.verdict}, findings imply {expected}")
        if len(self.reasons) != len(self.findings):
            raise ValueError(f"episode {self.episode_uuid}: {len(self.findings)} findings, {len(self.reasons)} reasons")
        return self


class StoredCapture(StrictModel):
    capture_id: str
    files: dict[str, str]


class RawStoreManifest(StrictModel):
    schema_version: Literal["demogate.raw_store/2"] = RAW_STORE_SCHEMA
    session_id: str
    session_sha256: str
    episodes: list[StoredEpisode]
    captures: list[StoredCapture]
    source: str = Field(description="the source path as configured, e.g. data/capture")
    source_kind: Literal["capture_sim", "hdf5", "lerobot"]
    provenance: Provenance = Field(description="native, or converted by an importer")
    source_objects: dict[str, str] = Field(
        description="imported sources only: original file (relative to source) -> sha256, stored as an object")
    not_applicable: list[NotApplicable] = Field(
        description="what the pipeline expects but this source cannot provide (imported sources)")
