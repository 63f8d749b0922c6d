import numpy as np
import pytest

from demogate.errors import InputError
from demogate.video import VideoError, decode_video, encode_video, probe_video


def _smooth_frames(n=12, h=32, w=48):
    # Gradients survive 4:2:0 chroma subsampling far better than noise, so lossy checks stay tight.
    yy, xx = np.mgrid[0:h, 0:w]
    frames = np.empty((n, h, w, 3), dtype=np.uint8)
    for i in range(n):
        frames[i, ..., 0] = (xx * 255 // (w - 1) + 5 * i) % 256
        frames[i, ..., 1] = yy * 255 // (h - 1)
        frames[i, ..., 2] = 128
    return frames


def test_lossless_round_trip_is_bit_exact(tmp_path):
    frames = np.random.default_rng(0).integers(0, 256, (10, 16, 24, 3), dtype=np.uint8)
    path = tmp_path / "exact.mp4"
    encode_video(path, frames, fps=15, codec="libx264rgb", crf=0)
    out = decode_video(path)
    assert out.dtype == np.uint8 and out.shape == frames.shape
    np.testing.assert_array_equal(out, frames)
    assert probe_video(path) == (10, 24, 16, 15.0)
    assert not list(tmp_path.glob("*.partial"))


def test_lossy_round_trip_is_close(tmp_path):
    frames = _smooth_frames()
    path = tmp_path / "lossy.mp4"
    encode_video(path, frames, fps=29.97, crf=18)
    out = decode_video(path)
    assert out.shape == frames.shape
    assert np.abs(out.astype(int) - frames.astype(int)).mean() < 4.0
    n, w, h, fps = probe_video(path)
    assert (n, w, h) == (12, 48, 32)
    assert fps == pytest.approx(29.97, abs=1e-3)


def test_probe_counts_frames_in_matroska(tmp_path):
    path = tmp_path / "clip.mkv"
    encode_video(path, _smooth_frames(n=7), fps=10)
    assert probe_video(path)[0] == 7


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9])
def test_truncated_file_raises_naming_it(tmp_path, keep):
    path = tmp_path / "cam_front.mp4"
    encode_video(path, _smooth_frames(n=30), fps=10, crf=0)
    data = path.read_bytes()
    broken = tmp_path / "cam_front_truncated.mp4"
    broken.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ValueError, match="cam_front_truncated.mp4") as info:
        decode_video(broken)
    assert isinstance(info.value, InputError)  # stages report it like any other bad input


def test_garbage_and_missing_files_raise(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video" * 50)
    with pytest.raises(VideoError, match="junk.mp4"):
        decode_video(junk)
    with pytest.raises(VideoError, match="junk.mp4"):
        probe_video(junk)
    with pytest.raises(VideoError, match="absent.mp4"):
        decode_video(tmp_path / "absent.mp4")


def test_encode_rejects_bad_input_without_leaving_files(tmp_path):
    with pytest.raises(VideoError, match="even width and height"):
        encode_video(tmp_path / "odd.mp4", np.zeros((2, 31, 32, 3), np.uint8), fps=10)
    with pytest.raises(VideoError, match="uint8"):
        encode_video(tmp_path / "f.mp4", np.zeros((2, 32, 32, 3), np.float32), fps=10)
    with pytest.raises(VideoError, match="no frames"):
        encode_video(tmp_path / "e.mp4", np.zeros((0, 32, 32, 3), np.uint8), fps=10)
    assert list(tmp_path.iterdir()) == []
