"""Small PyAV wrappers for writing, reading and probing RGB video files.

LeRobot encodes its own dataset videos (see ``demogate.lerobot_io``); these helpers serve the stages
that handle raw camera recordings and QA previews, and the tests that need real video on disk.
"""

from __future__ import annotations

import contextlib

from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from demogate.errors import InputError


class VideoError(InputError, ValueError):
    """A video that cannot be written or read; a ``ValueError`` too, so plain callers can catch that."""

    def __init__(self, file: str | Path, message: str):
        super().__init__(str(file), message)

# Codecs whose native input is RGB; everything else goes through a YUV conversion.
_RGB_CODECS = {"libx264rgb": "rgb24"}


def _fps_fraction(fps: float) -> Fraction:
    # 29.97-style rates must stay exact rationals or the container time base drifts.
    return Fraction(fps).limit_denominator(1001)


def encode_video(
    path: str | Path,
    frames: np.ndarray,
    fps: float,
    codec: str = "libx264",
    *,
    crf: int | None = 23,
    pix_fmt: str | None = None,
    preset: str | None = None,
    gop: int | None = None,
    options: dict[str, str] | None = None,
) -> None:
    """Encode ``frames`` (uint8, ``(F, H, W, 3)``, RGB) into a video file at ``path``.

    ``pix_fmt`` defaults to ``yuv420p`` (widely decodable, needs even H and W) or to ``rgb24`` for
    ``libx264rgb``; ``codec="libx264rgb", crf=0`` is bit-exact. ``options`` are passed to the encoder
    verbatim and win over ``crf``/``preset``/``gop``.
    """
    path = Path(path)
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise VideoError(path, f"frames must be uint8 (F, H, W, 3), got {frames.dtype} {frames.shape}")
    if frames.shape[0] == 0:
        raise VideoError(path, "refusing to write a video with no frames")
    if fps <= 0:
        raise VideoError(path, f"fps must be positive, got {fps}")
    n, height, width, _ = frames.shape
    pix_fmt = pix_fmt or _RGB_CODECS.get(codec, "yuv420p")
    if pix_fmt in {"yuv420p", "yuvj420p", "nv12"} and (height % 2 or width % 2):
        # x264 rejects odd sizes with 4:2:0 chroma; fail here with the file name instead of deep in FFmpeg.
        raise VideoError(path, f"{pix_fmt} needs even width and height, got {width}x{height}")

    opts: dict[str, str] = {}
    if crf is not None:
        opts["crf"] = str(crf)
    if preset is not None:
        opts["preset"] = preset
    if gop is not None:
        opts["g"] = str(gop)
    opts.update(options or {})

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    try:
        fmt = _container_format(path)
        # faststart puts the mp4 index first, so a later truncation shows up as missing frames
        # (caught by decode_video) rather than only as an unreadable file.
        copts = {"movflags": "+faststart"} if fmt in {"mp4", "mov"} else {}
        with av.open(str(tmp), mode="w", format=fmt, container_options=copts) as out:
            stream = out.add_stream(codec, rate=_fps_fraction(fps))
            stream.width = width
            stream.height = height
            stream.pix_fmt = pix_fmt
            stream.options = opts
            for i in range(n):
                frame = av.VideoFrame.from_ndarray(frames[i], format="rgb24")
                for packet in stream.encode(frame):
                    out.mux(packet)
            for packet in stream.encode():
                out.mux(packet)
        # Rename last so a crash mid-encode never leaves a plausible-looking file at ``path``.
        tmp.replace(path)
    except av.FFmpegError as exc:
        tmp.unlink(missing_ok=True)
        raise VideoError(path, f"encoding with {codec}/{pix_fmt} failed: {exc}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _container_format(path: Path) -> str | None:
    # The temp name ends in ".partial", so FFmpeg cannot guess the muxer from it.
    return {".mp4": "mp4", ".mkv": "matroska", ".mov": "mov", ".avi": "avi", ".webm": "webm"}.get(
        path.suffix.lower()
    )


@contextlib.contextmanager
def _first_video_stream(path: Path, what: str):
    """Open ``path`` and yield (container, first video stream); FFmpeg errors name the file."""
    if not path.is_file():
        raise VideoError(path, "no such video file")
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise VideoError(path, "no video stream")
            yield container, container.streams.video[0]
    except av.FFmpegError as exc:
        raise VideoError(path, f"{what} video: {exc}") from exc


def decode_video(path: str | Path) -> np.ndarray:
    """Decode every frame of the first video stream as uint8 RGB ``(F, H, W, 3)``.

    Raises ``VideoError`` (a ``ValueError``) naming the file if it cannot be opened or decoded, or if
    it holds fewer frames than its container header announces (a truncated file).
    """
    path = Path(path)
    with _first_video_stream(path, "undecodable") as (container, stream):
        announced = int(stream.frames or 0)
        frames = [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)]
    if not frames:
        raise VideoError(path, "video decoded to zero frames")
    if announced and len(frames) < announced:
        raise VideoError(path, f"truncated video: decoded {len(frames)} of {announced} frames")
    return np.stack(frames)


def probe_video(path: str | Path) -> tuple[int, int, int, float]:
    """Return ``(n_frames, width, height, fps)`` of the first video stream, reading every packet but decoding none."""
    path = Path(path)
    with _first_video_stream(path, "unreadable") as (container, stream):
        announced = int(stream.frames or 0)
        # Counting packets reads the whole file without decoding pixels: a truncated file has fewer
        # packets than its header announces (and Matroska/WebM headers announce none).
        n_frames = sum(1 for p in container.demux(stream) if p.size > 0)
        if announced and n_frames < announced:
            raise VideoError(path, f"truncated video: {n_frames} of {announced} frames present")
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        fps = float(rate) if rate else 0.0
        return n_frames, int(stream.codec_context.width), int(stream.codec_context.height), fps
