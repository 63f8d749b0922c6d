"""The immutable, content-addressed raw store written by ingest."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

RAW_STORE_SCHEMA = "demogate.raw_store/1"


class StoredEpisode(StrictModel):
    episode_uuid: str
    block_id: str
    files: dict[str, str] = Field(description="file name in the episode -> sha256 of its content")
    frames: dict[str, int] = Field(description="camera -> decoded video frames")
    samples: dict[str, int] = Field(description="stream -> rows")


class StoredCapture(StrictModel):
    capture_id: str
    files: dict[str, str]


class RawStoreManifest(StrictModel):
    schema_version: Literal["demogate.raw_store/1"] = RAW_STORE_SCHEMA
    session_id: str
    session_sha256: str
    episodes: list[StoredEpisode]
    captures: list[StoredCapture]
    source: str = Field(description="what the raw session came from, e.g. capture_sim")
