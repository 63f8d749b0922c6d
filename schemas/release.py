"""Release manifest (seed 000 section 7.3) and its lineage sidecar."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

RELEASE_SCHEMA = "demogate.release_manifest/1"
LINEAGE_SCHEMA = "demogate.release_lineage/1"


class FeatureEntry(StrictModel):
    """Observation/action dictionary entry of the exported dataset."""

    dtype: str
    shape: list[int]
    names: list[str] | None
    unit: str
    frame: str | None
    source: str = Field(description="raw stream and field this feature comes from")


class ReleaseEpisode(StrictModel):
    episode_uuid: str
    lerobot_index: int
    operator_id: str
    object_instance: str
    scene_id: str
    block_id: str
    calibration_epochs: dict[str, str]
    verdict: str
    n_frames: int
    raw_hashes: dict[str, str]


class ReleaseManifest(StrictModel):
    schema_version: Literal["demogate.release_manifest/1"] = RELEASE_SCHEMA
    version: str
    parent_version: str | None
    repo_id: str
    dataset_dir: str
    fps: int
    robot: str
    task_card: dict
    features: dict[str, FeatureEntry]
    episodes: list[ReleaseEpisode]
    calibration_epochs: list[str]
    splits: dict[str, str] = Field(description="split name -> manifest query hash")
    gate_verdicts: dict[str, dict[str, str]] = Field(description="gate -> episode uuid -> verdict")
    stream_health: dict[str, dict[str, float]]
    projection: dict[str, float]
    safety_counts: dict[str, int]
    params_hash: str
    input_hashes: dict[str, str]
    lock_file_sha256: str
    lerobot_version: str
    recorder_versions: list[str]

    @property
    def episode_uuids(self) -> list[str]:
        return [e.episode_uuid for e in self.episodes]


class ReleaseLineage(StrictModel):
    """Written beside the manifest: values that change per commit stay out of DVC-tracked outputs."""

    schema_version: Literal["demogate.release_lineage/1"] = LINEAGE_SCHEMA
    version: str
    parent_version: str | None
    manifest_sha256: str
    code_commit: str
    code_dirty: bool
    created_at: str
