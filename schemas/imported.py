"""Recordings converted from a foreign format into the raw episode model, and where they come from.

An imported episode is stored exactly like a native one (``episode.json`` + one Parquet table per
stream + one video per camera), but its record is an :class:`ImportedEpisodeRecord`: the native
:class:`~schemas.raw.EpisodeRecord` with every field a foreign format may not carry made nullable.
``None`` means *unknown*, never "zero" or "none happened", and every ``None`` must be named in
``unknown_fields`` (a validator enforces it) so no reader can mistake a gap for a measurement.

Imported streams follow their own dictionary (built by the importer from what the source holds,
with the source's units as declared by the source config): foreign data rarely has the native
streams' semantics, and renaming, say, a LeRobot ``action`` to ``action.sent`` would be exactly the
intent/command confusion this project exists to prevent. Time columns the source never recorded
(sequence numbers, arrival times) are absent from the tables and listed in ``time_columns``.

The ``source`` params section (``conf/source/``) is here too: ingest and the importer library both read it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from schemas.common import Provenance, StrictModel
from schemas.raw import (
    TIME_COLUMNS,
    AuthorityTransition,
    ClockDomain,
    EpisodeRecord,
    OperatorOutcome,
    ResetRecord,
    SafetyEvent,
    SessionRecord,
)

IMPORTED_EPISODE_SCHEMA = "demogate.imported_episode/1"
IMPORTED_SESSION_SCHEMA = "demogate.imported_session/1"
IMPORTED_BLOCK_ID = "imported"

SourceFormat = Literal["hdf5_seed001", "lerobot_v3"]


# ------------------------------------------------------------------------------------------------
# The `source` params section
# ------------------------------------------------------------------------------------------------


CollectionPlan = dict[str, list[str]]  # coverage dimension -> values the collection was asked for


class CaptureSimSource(StrictModel):
    """A native raw session directory, as capture_sim (or a real recorder) writes it."""

    kind: Literal["capture_sim"]
    path: str
    collection_plan: CollectionPlan = Field(default_factory=dict)


class Hdf5Units(StrictModel):
    """Units of the seed-001 pose vectors. HDF5 files of that recorder carry none, so they are declared
    here (Dobot's ToolVectorActual reports mm and degrees) and recorded as a declaration, not a fact."""

    position: Literal["mm", "m"]
    rotation: Literal["deg", "rad"]
    rotation_convention: str = Field(description="Euler convention of rx, ry, rz, e.g. 'euler_xyz_extrinsic'")
    gripper: str = Field(description="unit of the gripper opening; 'unknown' where nobody knows")
    timestamps: Literal["s", "ms", "ns"]


class Hdf5Source(StrictModel):
    """One HDF5 file per episode in the layout of seed 001 section 4.1 (a file, or a directory of them)."""

    kind: Literal["hdf5"]
    path: str
    robot: str | None = Field(description="robot model; None: take metadata/robot_type, else unknown")
    camera: str = Field(description="name the colour camera gets in the internal model")
    camera_fps: float = Field(gt=0, description="nominal camera rate the recorder targeted")
    frame: str = Field(description="frame the poses are expressed in")
    units: Hdf5Units
    collection_plan: CollectionPlan = Field(default_factory=dict)


class LeRobotSource(StrictModel):
    """A LeRobotDataset v3 directory written by someone else."""

    kind: Literal["lerobot"]
    path: str
    collection_plan: CollectionPlan = Field(default_factory=dict)


SourceConfig = Annotated[CaptureSimSource | Hdf5Source | LeRobotSource, Field(discriminator="kind")]


# ------------------------------------------------------------------------------------------------
# Imported records
# ------------------------------------------------------------------------------------------------


class ImportedClockDomain(ClockDomain):
    """A foreign clock: its offset to the episode timeline may be known by definition while its
    uncertainty is not (e.g. values the source already resampled to camera time)."""

    offset_uncertainty_s: float | None = Field(ge=0, description="None: unknown")


class CameraInfo(StrictModel):
    """Intrinsics as the source recorded them; calibrate's registry remains the reference."""

    K: list[list[float]]
    distortion: list[float]
    distortion_model: str
    source: str = Field(description="where in the source file these came from")


class NotApplicable(StrictModel):
    """Something the pipeline expects that this source cannot provide; reported, never faked."""

    item: str
    reason: str


class ImportSource(StrictModel):
    format: SourceFormat
    format_version: str
    importer_version: str
    path: str = Field(description="the source path as configured")
    files: dict[str, str] = Field(description="source file (relative to path) -> sha256; stored as raw objects")


class EpisodeSourceRef(StrictModel):
    """Where exactly in the source this episode was read from."""

    file: str = Field(description="source file relative to the source path")
    sha256: str
    locator: str = Field(description="position inside the file, e.g. 'episode_index=3'; '' for a whole file")


# Fields an importer may leave unknown (None); each None must be named in unknown_fields.
NULLABLE_EPISODE_FIELDS = ("operator_id", "object_instance", "scene_id", "robot", "dof", "task_card_version",
                           "authority_transitions", "safety_events", "outcome", "evaluation", "reset",
                           "safety_limits", "mapper_version", "recorder_version")


class ImportedEpisodeRecord(EpisodeRecord):
    schema_version: Literal["demogate.imported_episode/1"] = IMPORTED_EPISODE_SCHEMA
    provenance: Literal[Provenance.CONVERTED] = Provenance.CONVERTED
    operator_id: str | None
    object_instance: str | None
    scene_id: str | None
    robot: str | None
    dof: int | None
    task_card_version: str | None
    clock_domains: list[ImportedClockDomain]
    authority_transitions: list[AuthorityTransition] | None = Field(
        description="None: the source recorded no authority stream (not 'no transitions happened')")
    safety_events: list[SafetyEvent] | None = Field(description="None: the source recorded no safety events")
    outcome: OperatorOutcome | None
    reset: ResetRecord | None
    mapper_version: str | None
    recorder_version: str | None
    source: EpisodeSourceRef
    time_columns: list[str] = Field(description="time columns present in every stream table of this episode")
    tasks: list[str] = Field(description="task instructions as the source wrote them")
    semantics: dict[str, str] = Field(description="stream -> what it means in demogate's vocabulary, as far as known")
    camera_info: dict[str, CameraInfo] = Field(default_factory=dict, description="camera -> source intrinsics")
    source_metadata: dict[str, str | int | float | bool] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _unknowns_are_named(self) -> "ImportedEpisodeRecord":
        unnamed = [f for f in NULLABLE_EPISODE_FIELDS if getattr(self, f) is None and f not in self.unknown_fields]
        if unnamed:
            raise ValueError(f"fields {unnamed} are None but not listed in unknown_fields")
        for domain in self.clock_domains:
            key = f"clock_domains.{domain.name}.offset_uncertainty_s"
            if domain.offset_uncertainty_s is None and key not in self.unknown_fields:
                raise ValueError(f"{key} is None but not listed in unknown_fields")
        for name in set(TIME_COLUMNS) - set(self.time_columns):
            if f"streams.*.{name}" not in self.unknown_fields:
                raise ValueError(f"time column {name} is absent but streams.*.{name} is not in unknown_fields")
        if not {"t_event", "clock_domain"} <= set(self.time_columns):
            raise ValueError("an imported stream needs at least t_event and clock_domain")
        if any(s.provenance != Provenance.CONVERTED for s in self.streams):
            raise ValueError("every stream of an imported episode has provenance 'converted'")
        return self


class ImportedSessionRecord(SessionRecord):
    schema_version: Literal["demogate.imported_session/1"] = IMPORTED_SESSION_SCHEMA
    robot: str | None
    task_card_version: str | None
    recorder_version: str | None
    source: ImportSource
    not_applicable: list[NotApplicable]
