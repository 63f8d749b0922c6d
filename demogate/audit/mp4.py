"""Frame presentation times of an mp4's first video track, read from its sample table, not by demuxing.

Demuxing with PyAV hands every packet to Python (~4 us each) after importing PyAV (~0.1 s), while the
per-episode frame count only needs each sample's time and whether its bytes are in the file. The ``moov``
box holds exactly that: ``stts``/``ctts`` give each sample's time, ``stsz``/``stsc``/``stco`` where its bytes
sit. A sample counts as present when its first byte lies inside the file, as FFmpeg's demuxer returns a
sample cut short by a truncation and nothing after it.

Only the layout LeRobot's encoder writes, and its common relatives, is read here (ISO BMFF with one sample
table per track, at most one edit with rate 1, optionally after an empty edit). Anything else raises
``Unsupported`` and the caller demuxes with PyAV instead, so an unusual file costs time, not correctness.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Boxes whose children are boxes, on the path moov -> trak -> mdia -> minf -> stbl.
CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl", b"edts"}


class Unsupported(Exception):
    """A layout this reader does not interpret; demux the file instead."""


@dataclass(frozen=True)
class SampleTimes:
    times: np.ndarray  # seconds, presentation order as stored, of the samples whose bytes are in the file
    fps: float | None  # samples per second over the track's duration
    size: tuple[int, int] | None  # (height, width) of the first sample description


def _boxes(data: bytes | memoryview, start: int = 0, end: int | None = None):
    """(type, payload start, payload end) of each box in data[start:end]."""
    end = len(data) if end is None else end
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack_from(">I4s", data, pos)
        header = 8
        if size == 1:
            if pos + 16 > end:
                raise Unsupported("box header cut short")
            size, header = struct.unpack_from(">Q", data, pos + 8)[0], 16
        elif size == 0:
            size = end - pos
        if size < header or pos + size > end:
            raise Unsupported(f"box {kind!r} runs past its parent")
        yield kind, pos + header, pos + size
        pos += size


def _children(data: memoryview, start: int, end: int) -> dict[bytes, tuple[int, int]]:
    out: dict[bytes, tuple[int, int]] = {}
    for kind, lo, hi in _boxes(data, start, end):
        out.setdefault(kind, (lo, hi))
    return out


def _top_level(path: Path) -> tuple[bytes, int]:
    """The moov box's bytes and the file size, reading only box headers and moov itself."""
    size = path.stat().st_size
    moov = None
    with open(path, "rb") as fh:
        pos = 0
        while pos + 8 <= size:
            fh.seek(pos)
            head = fh.read(16)
            box_size, kind = struct.unpack_from(">I4s", head)
            header = 8
            if box_size == 1:
                box_size, header = struct.unpack_from(">Q", head, 8)[0], 16
            elif box_size == 0:
                box_size = size - pos
            if box_size < header:
                raise Unsupported(f"box {kind!r} of size {box_size}")
            if kind == b"moof":
                raise Unsupported("fragmented mp4")
            if kind == b"moov":
                if pos + box_size > size:
                    raise Unsupported("moov cut short")
                fh.seek(pos + header)
                moov = fh.read(box_size - header)
            pos += box_size
    if moov is None:
        raise Unsupported("no moov box")
    return moov, size


def _table(data: memoryview, lo: int, hi: int, columns: int, header: int = 8) -> np.ndarray:
    """A full box's entry table of big-endian uint32 columns: (entries, columns)."""
    count = struct.unpack_from(">I", data, lo + header - 4)[0]
    need = lo + header + 4 * columns * count
    if need > hi:
        raise Unsupported("sample table shorter than its entry count")
    return np.frombuffer(data, ">u4", count * columns, lo + header).reshape(count, columns).astype(np.int64)


def _video_track(moov: memoryview) -> tuple[int, int]:
    for kind, lo, hi in _boxes(moov):
        if kind != b"trak":
            continue
        mdia = _children(moov, lo, hi).get(b"mdia")
        if mdia is None:
            continue
        hdlr = _children(moov, *mdia).get(b"hdlr")
        if hdlr is not None and bytes(moov[hdlr[0] + 8:hdlr[0] + 12]) == b"vide":
            return lo, hi
    raise LookupError("no video stream")


def _movie_timescale(moov: memoryview) -> int:
    mvhd = _children(moov, 0, len(moov)).get(b"mvhd")
    if mvhd is None:
        raise Unsupported("no mvhd")
    version = moov[mvhd[0]]
    return struct.unpack_from(">I", moov, mvhd[0] + (20 if version == 1 else 12))[0]


def _edit_shift(moov: memoryview, trak: dict, track_scale: int, media_duration: int) -> int:
    """Ticks added to every sample time by the edit list, as FFmpeg applies it."""
    if b"edts" not in trak:
        return 0
    elst = _children(moov, *trak[b"edts"]).get(b"elst")
    if elst is None:
        return 0
    lo, hi = elst
    version = moov[lo]
    count = struct.unpack_from(">I", moov, lo + 4)[0]
    fmt, step = (">QqHH", 20) if version == 1 else (">IiHH", 12)
    if lo + 8 + step * count > hi:
        raise Unsupported("edit list shorter than its entry count")
    edits = [struct.unpack_from(fmt, moov, lo + 8 + i * step) for i in range(count)]
    movie_scale = _movie_timescale(moov)
    shift = 0
    if edits and edits[0][1] == -1:  # an empty edit delays the track
        shift = edits.pop(0)[0] * track_scale // movie_scale
    if not edits:
        return shift
    if len(edits) > 1:
        raise Unsupported("more than one edit")
    duration, media_time, rate, _ = edits[0]
    if rate != 1 or media_time < 0:
        raise Unsupported("edit with a rate other than 1")
    if duration and duration * track_scale < (media_duration - media_time) * movie_scale - track_scale * movie_scale:
        raise Unsupported("edit ends before the media")  # FFmpeg would drop the samples past it
    return shift - media_time


def read_sample_times(path: str | Path) -> SampleTimes:
    """Presentation times of the first video track's samples present in the file.

    Raises ``LookupError`` when the file holds no video track, ``Unsupported`` for layouts left to a demuxer.
    """
    path = Path(path)
    raw, file_size = _top_level(path)
    moov = memoryview(raw)
    try:
        lo, hi = _video_track(moov)
        trak = _children(moov, lo, hi)
        mdia = _children(moov, *trak[b"mdia"])
        mdhd = mdia[b"mdhd"][0]
        scale = struct.unpack_from(">I", moov, mdhd + (20 if moov[mdhd] == 1 else 12))[0]
        stbl = _children(moov, *_children(moov, *mdia[b"minf"])[b"stbl"])
        deltas = _table(moov, *stbl[b"stts"], 2)
        stsz = stbl[b"stsz"]
        constant, count = struct.unpack_from(">II", moov, stsz[0] + 4)
        sizes = np.full(count, constant, np.int64) if constant else _table(moov, *stsz, 1, header=12)[:, 0]
        chunks = _table(moov, *stbl[b"stsc"], 3)
        if b"stco" in stbl:
            offsets = _table(moov, *stbl[b"stco"], 1)[:, 0]
        else:
            co64 = stbl[b"co64"]
            n = struct.unpack_from(">I", moov, co64[0] + 4)[0]
            offsets = np.frombuffer(moov, ">u8", n, co64[0] + 8).astype(np.int64)
        stsd = stbl[b"stsd"][0]
        width, height = struct.unpack_from(">HH", moov, stsd + 8 + 8 + 24)
    except KeyError as exc:
        raise Unsupported(f"missing box {exc}") from None
    except struct.error as exc:
        raise Unsupported(f"box cut short ({exc})") from None
    ticks = np.repeat(deltas[:, 1], deltas[:, 0])
    if len(ticks) != count or not len(chunks) or chunks[0, 0] != 1:
        raise Unsupported("sample tables disagree on the sample count")
    dts = np.concatenate([[0], np.cumsum(ticks)[:-1]]) if count else np.empty(0, np.int64)
    media_duration = int(ticks.sum())
    pts = dts
    if b"ctts" in stbl:
        ctts = _table(moov, *stbl[b"ctts"], 2)
        shifts = np.repeat(ctts[:, 1].astype(np.uint32).view(np.int32).astype(np.int64), ctts[:, 0])
        if len(shifts) != count:
            raise Unsupported("ctts disagrees on the sample count")
        pts = dts + shifts
    pts = pts + _edit_shift(moov, trak, scale, media_duration)
    if count and pts.min() < 0:
        raise Unsupported("samples before the edit's start")  # FFmpeg would drop them
    # stsc runs: (first chunk, samples per chunk) until the next run's first chunk.
    firsts = np.append(chunks[:, 0], len(offsets) + 1)
    per_chunk = np.repeat(chunks[:, 1], np.diff(firsts))
    if len(per_chunk) != len(offsets) or int(per_chunk.sum()) != count:
        raise Unsupported("chunk table disagrees on the sample count")
    chunk_of = np.repeat(np.arange(len(offsets)), per_chunk)
    before = np.concatenate([[0], np.cumsum(sizes)[:-1]])  # bytes of all earlier samples
    chunk_first = np.concatenate([[0], np.cumsum(per_chunk)[:-1]])
    starts = offsets[chunk_of] + before - before[chunk_first[chunk_of]] if count else np.empty(0, np.int64)
    present = (starts < file_size) & (sizes > 0)
    fps = count * scale / media_duration if media_duration else None
    # Ticks times the time base, as PyAV computes a packet's time, so both give the same floats.
    return SampleTimes(pts[present] * (1.0 / scale), fps, (height, width))
