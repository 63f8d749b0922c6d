"""gate_e, release candidate: the release survives reload, windowing, batching and export, and traces to raw.

Checks, each a promotion rule:

- one episode window and one batch after reload equal the aligned source (values, dtypes, shapes, event
  times, masks, task, episode boundaries);
- export -> reload: that episode, as reloaded, is written back out through our writer into a temporary
  LeRobot dataset and reloaded; every feature (``demogate.*``, state, action, images) keeps its values,
  dtype, shape, timestamps, masks, task and boundaries, and loader windows agree item by item;
- batch QA (seed 000 5.2) on windows sampled at the start, middle and end of every episode: the event
  time (``demogate.t_event``) of each window frame sits at the requested offset within half a frame,
  padding exactly where the request leaves the episode; windows across a gap in the master timeline
  itself are listed, not hidden. Observation interpolation and action hold stay apart: the action at a
  frame is a sent command as it was sent (a raw row, no interpolation), the latest one at that instant,
  while observations carry their interpolation mask;
- decode drift: frames sampled across each episode, decoded from the release video, match the raw
  video frame the aligned table names better than its neighbours;
- one sample is traced from the manifest to its raw objects, whose content hashes must still match, and
  to the raw row of the sent-action stream that sample carries.

A failure rejects promotion: the stage exits non-zero and training never sees the release.
"""

from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np
import torch

from demogate.gatekit import Findings, write_gate
from demogate.io import column_array, read_model, read_table, sha256_file
from demogate.lerobot_io import (
    EPISODE_UUID_INDEX_KEY,
    EXTRA_PREFIX,
    IMAGE_PREFIX,
    T_EVENT_KEY,
    AlignedEpisodeFrames,
    iter_episode_video_frames,
    load_dataset,
    read_columns,
    read_episode_map,
    write_dataset,
)
from demogate.rawstore import RawStore, object_path
from demogate.stage import atomic_outputs, read_not_applicable, run_stage
from schemas.aligned import MASK_KINDS, AlignedIndex
from schemas.common import Verdict
from schemas.gates import GateReport
from schemas.imported import NotApplicable
from schemas.release import ReleaseManifest
from schemas.release_store import GATE_E_RELEASE_TABLE

RELEASE = Path("data/release")
ALIGNED = Path("data/aligned")
STORE = Path("data/raw_store")
REPORT = Path("reports/gates/gate_e.json")
SUMMARY = Path("summaries/gate_e.json")

# LeRobot's bookkeeping columns: rewritten by any writer, compared as boundaries, not as values.
LEROBOT_INDEX_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
OBS_WINDOW = (-2, -1, 0)       # frames, relative to the sample
ACTION_CHUNK = (0, 1, 2)
WINDOWS_PER_EPISODE = 12       # besides the first and last frames and the middle one
DRIFT_HALF_WINDOW = 7          # frames either side of the start, middle and end samples
# Lossy re-encoding moves pixels by a few levels; a wrong frame in a moving scene by far more.
EXPORT_PIXEL_TOLERANCE = 6.0   # mean |difference| in levels, export vs release frame
IDENTICAL_NEIGHBOURS = 0.25    # mean |difference| below which two raw frames cannot be told apart
DECISIVE_FRACTION = 0.1        # of the neighbour difference: the margin a window's best match must win by
STILL_FRACTION = 0.25          # of the codec noise: neighbour differences below it make a window undecidable
SENT_ACTION_STREAM = "action.sent"
OBSERVATION_STREAM = "joint_state"


def _mask_key(stream: str) -> str:
    return EXTRA_PREFIX + "mask_" + stream.replace(".", "_")


# ----------------------------------------------------------------------------------------------------
# Export -> reload
# ----------------------------------------------------------------------------------------------------


def _value_keys(dataset) -> list[str]:
    return [k for k, ft in dataset.meta.features.items() if ft["dtype"] not in ("video", "image")]


def _episode_images(root: Path, dataset, episode_index: int) -> dict[str, np.ndarray]:
    out = {}
    for key in dataset.meta.video_keys:
        frames = sorted(iter_episode_video_frames(root, key, [episode_index]), key=lambda f: f[1])
        out[key] = np.stack([image for _, _, image in frames])
    return out


def export_episode(dataset, root: Path, episode_index: int, out_root: Path) -> Path:
    """The reloaded episode, exactly as the loader returns it, written out again through our writer."""
    columns = read_columns(dataset, _value_keys(dataset), episode_index=episode_index)
    images = _episode_images(root, dataset, episode_index)
    features = {k: {"dtype": ft["dtype"], "shape": tuple(ft["shape"]), "names": ft.get("names")}
                for k, ft in dataset.meta.features.items() if k not in LEROBOT_INDEX_KEYS}
    task_index = int(columns["task_index"][0, 0])
    task = str(dataset.meta.tasks.index[dataset.meta.tasks["task_index"] == task_index][0])
    uuid = read_episode_map(root)[int(columns[EPISODE_UUID_INDEX_KEY][0, 0])]
    extras = {k: v for k, v in columns.items()
              if k.startswith(EXTRA_PREFIX) and k not in (T_EVENT_KEY, EPISODE_UUID_INDEX_KEY)}
    episode = AlignedEpisodeFrames(
        episode_uuid=uuid, t=columns[T_EVENT_KEY][:, 0], state=columns["observation.state"],
        action=columns["action"], images={k[len(IMAGE_PREFIX):]: v for k, v in images.items()},
        extras=extras, task=task)
    write_dataset(out_root, dataset.meta.repo_id, dataset.meta.fps, features, [episode],
                  robot_type=dataset.meta.robot_type or "unknown", video_codec="libx264")
    return out_root


def round_trip_differences(release, release_root: Path, release_episode: int, exported,
                           exported_root: Path) -> list[str]:
    """What changed between a release episode and its export -> reload; empty when nothing did."""
    problems = []
    for key, ft in release.meta.features.items():
        other = exported.meta.features.get(key)
        if other is None:
            problems.append(f"{key}: missing after export")
        elif (ft["dtype"], list(ft["shape"])) != (other["dtype"], list(other["shape"])):
            problems.append(f"{key}: {ft['dtype']} {list(ft['shape'])} became {other['dtype']} {list(other['shape'])}")
    keys = [k for k in _value_keys(release) if k in exported.meta.features and k not in ("episode_index", "index")]
    before = read_columns(release, keys, episode_index=release_episode)
    after = read_columns(exported, keys, episode_index=0)
    for key in keys:
        if key == EPISODE_UUID_INDEX_KEY:
            continue  # an index into each dataset's own episode map: compared as uuids below
        if before[key].dtype != after[key].dtype or before[key].shape != after[key].shape:
            problems.append(f"{key}: stored {before[key].dtype} {before[key].shape} became "
                            f"{after[key].dtype} {after[key].shape}")
        elif not np.array_equal(before[key], after[key]):
            rows = np.flatnonzero(np.any((before[key] != after[key]).reshape(len(before[key]), -1), axis=1))
            problems.append(f"{key}: values differ in {len(rows)} frame(s), first at frame {int(rows[0])}")
    uuid_before = read_episode_map(release_root)[int(before[EPISODE_UUID_INDEX_KEY][0, 0])]
    uuid_after = read_episode_map(exported_root)[int(after[EPISODE_UUID_INDEX_KEY][0, 0])]
    if uuid_before != uuid_after:
        problems.append(f"episode uuid {uuid_before} became {uuid_after}")
    length = int(release.meta.episodes["length"][release_episode])
    if int(exported.meta.episodes["length"][0]) != length:
        problems.append(f"episode length {length} became {int(exported.meta.episodes['length'][0])}")
    task = lambda ds, i: str(ds.meta.tasks.index[ds.meta.tasks["task_index"] == i][0])  # noqa: E731
    if task(release, int(before["task_index"][0, 0])) != task(exported, int(after["task_index"][0, 0])):
        problems.append("task text changed")
    images_before = _episode_images(release_root, release, release_episode)
    images_after = _episode_images(exported_root, exported, 0)
    for key, frames in images_before.items():
        again = images_after.get(key)
        if again is None or again.shape != frames.shape:
            problems.append(f"{key}: {frames.shape} frames became {None if again is None else again.shape}")
            continue
        diff = np.abs(frames.astype(np.int16) - again).mean(axis=(1, 2, 3))
        if diff.max() > EXPORT_PIXEL_TOLERANCE:
            problems.append(f"{key}: frame {int(diff.argmax())} differs by {diff.max():.1f} levels after export")
    # The loader's view: the same windows, pad flags and dtypes through __getitem__ on both sides.
    start = int(release.meta.episodes["dataset_from_index"][release_episode])
    for k in sorted({0, length // 2, length - 1}):
        a, b = release[start + k], exported[k]
        for key, value in a.items():
            if key.startswith(IMAGE_PREFIX) or key in ("index", "episode_index", EPISODE_UUID_INDEX_KEY):
                continue
            other = b.get(key)
            if isinstance(value, torch.Tensor):
                if not isinstance(other, torch.Tensor) or other.dtype != value.dtype or other.shape != value.shape \
                        or not torch.equal(value, other):
                    problems.append(f"{key}: loader item at frame {k} differs after export")
            elif value != other:
                problems.append(f"{key}: loader item at frame {k} is {other!r}, was {value!r}")
    return problems


# ----------------------------------------------------------------------------------------------------
# Batch QA
# ----------------------------------------------------------------------------------------------------


def sampled_frames(n_frames: int, count: int = WINDOWS_PER_EPISODE) -> list[int]:
    return sorted({0, 1, n_frames // 2, n_frames - 2, n_frames - 1,
                   *np.linspace(0, n_frames - 1, count).round().astype(int).tolist()} & set(range(n_frames)))


@dataclass
class WindowQA:
    span_errors: list[str]
    pad_errors: list[str]
    master_gap_windows: list[dict]
    max_offset_error_s: float
    windows: int


def window_qa(dataset, starts: dict[int, int], lengths: dict[int, int], aligned_t: dict[int, np.ndarray],
              fps: int) -> WindowQA:
    """Event time of every window frame against its requested offset; pad flags against the episode ends."""
    offsets = sorted(set(OBS_WINDOW) | set(ACTION_CHUNK))
    span_errors, pad_errors, gaps, worst, count = [], [], [], 0.0, 0
    period = 1.0 / fps
    items = [(ep, k) for ep in sorted(starts) for k in sampled_frames(lengths[ep])]
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, [starts[ep] + k for ep, k in items]),
                                         batch_size=16, shuffle=False)
    position = 0
    for batch in loader:
        t_event = batch[T_EVENT_KEY].double().reshape(len(batch["index"]), len(offsets)).numpy()
        is_pad = batch[f"{T_EVENT_KEY}_is_pad"].numpy()
        for row in range(len(t_event)):
            ep, k = items[position]
            position += 1
            count += 1
            requested = k + np.asarray(offsets)
            expected_pad = (requested < 0) | (requested >= lengths[ep])
            if not np.array_equal(is_pad[row], expected_pad):
                pad_errors.append(f"episode {ep} frame {k}: pad flags {is_pad[row].astype(int).tolist()}, "
                                  f"expected {expected_pad.astype(int).tolist()}")
                continue
            real = ~expected_pad
            centre = t_event[row][offsets.index(0)]
            error = np.abs((t_event[row][real] - centre) - np.asarray(offsets)[real] * period)
            if error.max() > 0.5 * period:
                # A gap in the master timeline itself: the frames are right, the clock shows the lost frame.
                source = aligned_t[ep][requested[real]]
                # The loader returns event times as float32: equal to the source within its precision.
                if np.allclose(t_event[row][real], source, rtol=0, atol=1e-5 * max(1.0, float(np.abs(source).max()))):
                    gaps.append({"episode_index": ep, "frame": k, "span_s": float(source[-1] - source[0]),
                                 "requested_s": float((requested[real][-1] - requested[real][0]) * period)})
                    continue
                span_errors.append(f"episode {ep} frame {k}: event times {np.round(t_event[row][real], 4).tolist()} "
                                   f"for offsets {np.asarray(offsets)[real].tolist()} frames")
            worst = max(worst, float(error.max()))  # over windows not across a master gap
    return WindowQA(span_errors, pad_errors, gaps, worst, count)


def hold_and_interpolation(dataset, index, store: RawStore, aligned_dir: Path, uuid_of: dict[int, str],
                           lengths: dict[int, int]) -> tuple[list[str], list[str], int]:
    """(action-hold problems, observation-interpolation problems, frames checked).

    The action at a frame must be a raw sent command as sent (no interpolation), the latest one at that
    instant, and flagged as not interpolated; observations are resampled linearly and carry their
    interpolation flag as the aligned source has it.
    """
    hold, interp, checked = [], [], 0
    kinds = list(MASK_KINDS)
    for ep in sorted(lengths):
        uuid = uuid_of[ep]
        entry = index[uuid]
        methods = {s.stream: s.method for s in entry.streams}
        if methods.get(SENT_ACTION_STREAM) != "hold":
            hold.append(f"{uuid}: {SENT_ACTION_STREAM} resampled by {methods.get(SENT_ACTION_STREAM)!r}, not held")
        if methods.get(OBSERVATION_STREAM) not in ("linear", "slerp"):
            interp.append(f"{uuid}: {OBSERVATION_STREAM} resampled by {methods.get(OBSERVATION_STREAM)!r}")
        source = read_table(aligned_dir / "episodes" / entry.file)
        file = aligned_dir / "episodes" / entry.file
        cols = read_columns(dataset, ["action", _mask_key(SENT_ACTION_STREAM), _mask_key(OBSERVATION_STREAM)],
                            episode_index=ep)
        frames = np.asarray(sampled_frames(lengths[ep]))
        frames = np.unique(np.clip(frames[:, None] + np.asarray(ACTION_CHUNK), 0, lengths[ep] - 1))
        checked += len(frames)
        raw = read_table(store.path(uuid, f"{SENT_ACTION_STREAM}.parquet"))
        raw_seq = column_array(raw, "seq")
        first_row = {int(s): i for i, s in reversed(list(enumerate(raw_seq)))}
        raw_action = np.hstack([column_array(raw, "joint_target"),
                                column_array(raw, "gripper_target").reshape(-1, 1)]).astype(np.float32)
        raw_t = column_array(raw, "t_event")
        seq = column_array(source, f"{SENT_ACTION_STREAM}.seq", file)
        age = column_array(source, f"{SENT_ACTION_STREAM}.age", file)
        aligned_pad = column_array(source, f"{SENT_ACTION_STREAM}.mask.pad", file)
        release_mask = cols[_mask_key(SENT_ACTION_STREAM)]
        for k in frames:
            if release_mask[k, kinds.index("interpolated")]:
                hold.append(f"{uuid} frame {k}: the action is flagged interpolated; a command is held, never blended")
                continue
            if aligned_pad[k] or release_mask[k, kinds.index("pad")]:
                continue
            row = first_row.get(int(seq[k]))
            if row is None:
                hold.append(f"{uuid} frame {k}: sent seq {int(seq[k])} is not in the raw stream")
                continue
            if not np.array_equal(cols["action"][k], raw_action[row]):
                hold.append(f"{uuid} frame {k}: action is not raw sent command seq {int(seq[k])} as sent")
            elif not (age[k] >= 0 and (row + 1 >= len(raw_t) or raw_t[row + 1] - raw_t[row] > age[k] - 1e-9)):
                hold.append(f"{uuid} frame {k}: command seq {int(seq[k])} is not the latest one at the frame "
                            f"(age {age[k]:.4f} s)")
        for kind in ("interpolated", "pad"):
            expected = column_array(source, f"{OBSERVATION_STREAM}.mask.{kind}", file)[frames]
            got = cols[_mask_key(OBSERVATION_STREAM)][frames, kinds.index(kind)]
            if not np.array_equal(expected, got):
                interp.append(f"{uuid}: {OBSERVATION_STREAM} {kind} flags differ from the aligned source at "
                              f"{int(np.sum(expected != got))} frame(s)")
    return hold, interp, checked


# ----------------------------------------------------------------------------------------------------
# Decode drift
# ----------------------------------------------------------------------------------------------------


def raw_video_frames(path: Path, wanted: set[int]) -> dict[int, np.ndarray]:
    """The frames at ``wanted`` positions of a raw video, decoding the file once, keeping only those."""
    out = {}
    if not wanted:
        return out
    with av.open(str(path)) as container:
        for i, frame in enumerate(container.decode(container.streams.video[0])):
            if i in wanted:
                out[i] = frame.to_ndarray(format="rgb24")
            if i >= max(wanted):
                break
    return out


def _thumbnail(image: np.ndarray, block: int = 4) -> np.ndarray:
    # Block means: codec noise is local and averages out, a frame's content (what moved) does not.
    h, w, c = image.shape
    h, w = h - h % block, w - w % block
    return image[:h, :w].astype(np.float32).reshape(h // block, block, w // block, block, c).mean(axis=(1, 3))


def _mad(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def drift_centres(n_frames: int, half_window: int = DRIFT_HALF_WINDOW) -> list[int]:
    """The start, middle and end sample of an episode, each with a whole window inside it."""
    return sorted({min(max(c, half_window), max(n_frames - 1 - half_window, 0))
                   for c in (0, n_frames // 2, n_frames - 1)})


def window_frames(centres: list[int], n_frames: int, half_window: int = DRIFT_HALF_WINDOW) -> set[int]:
    return {c + j for c in centres for j in range(-half_window, half_window + 1) if 0 <= c + j < n_frames}


def raw_frames_needed(named: np.ndarray, frames: set[int]) -> set[int]:
    return {int(named[k]) + d for k in frames for d in (-1, 0, 1) if named[k] >= 0 and named[k] + d >= 0}


def window_drift(release: dict[int, np.ndarray], raw: dict[int, np.ndarray], named: np.ndarray, centre: int,
                 half_window: int = DRIFT_HALF_WINDOW) -> tuple[str, dict[int, float] | None]:
    """One sample's verdict and its costs by shift: ``"ok"``, ``"drift"``, or a reason it cannot decide
    (``"identical"``, ``"indistinct"``, ``"padded"``, ``"undecodable"``).

    ``release`` and ``raw`` map frame positions to thumbnails (:func:`_thumbnail`); ``named[k]`` is the
    raw frame the aligned table names for release frame ``k`` (-1: none). The release frames of the
    window are compared with the named raw frames shifted by -1, 0 and +1: the unshifted match must be
    the best by a margin of ``DECISIVE_FRACTION`` of the mean neighbour difference. One lossy frame alone
    cannot decide this (h264 at a high crf leaves more difference to the right frame than motion leaves
    between neighbours); a window can, and a dropped or repeated frame shifts every later frame by one.
    Where neighbours differ by less than ``STILL_FRACTION`` of the codec noise, or neither match wins by
    that margin, the scene barely moves and the sample is skipped as ``"indistinct"``. Measured on the
    tiny releases: clean windows win by >= 0.31 of the neighbour difference, a dropped frame loses by
    >= 0.33; near-still windows (neighbours 0.17-0.34 levels apart under ~2 levels of codec noise) lean
    up to 0.28 towards the previous frame and are skipped.
    """
    frames = [k for k in range(centre - half_window, centre + half_window + 1)
              if 0 <= k < len(named) and named[k] >= 0 and all(int(named[k]) + d in raw for d in (-1, 0, 1))]
    if not frames:
        return "padded", None
    if any(k not in release for k in frames):
        return "undecodable", None
    steps = [_mad(raw[int(named[k])], raw[int(named[k]) + d]) for k in frames for d in (-1, 1)]
    if max(steps) <= IDENTICAL_NEIGHBOURS:
        return "identical", None
    cost = {d: float(np.mean([_mad(release[k], raw[int(named[k]) + d]) for k in frames])) for d in (-1, 0, 1)}
    # Neighbours closer to each other than a fraction of the codec noise (the named match's own cost)
    # cannot be told apart: skipped P-frame blocks carry the previous frame over and bias a near-still
    # window towards -1 by about the motion itself.
    if float(np.mean(steps)) < STILL_FRACTION * cost[0]:
        return "indistinct", cost
    # A one-frame shift moves the match by about the motion between neighbours; a difference well below
    # that is codec noise.
    decisive = DECISIVE_FRACTION * float(np.mean(steps))
    shifted = min((-1, 1), key=cost.get)
    if cost[shifted] - cost[0] > decisive:
        return "ok", cost
    if cost[0] - cost[shifted] > decisive:
        return "drift", cost
    return "indistinct", cost


def decode_drift(root: Path, dataset, index, store: RawStore, aligned_dir: Path, uuid_of: dict[int, str],
                 lengths: dict[int, int]) -> tuple[list[str], list[str], list[dict]]:
    """(drifted samples, skipped samples with the reason, one row per compared sample), per camera at the
    start, middle and end of every episode (:func:`window_drift`)."""
    drift, skipped, rows = [], [], []
    centres = {ep: drift_centres(n) for ep, n in lengths.items()}
    needed = {ep: window_frames(cs, lengths[ep]) for ep, cs in centres.items()}
    reasons = {"padded": "padded, no raw frame named",
               "identical": "the named raw frames and their neighbours are identical",
               "indistinct": "the scene barely moves: its raw neighbours differ by less than the codec "
                             "noise lets a match tell apart"}
    for key in dataset.meta.video_keys:
        camera = key[len(IMAGE_PREFIX):]
        release: dict[int, dict[int, np.ndarray]] = {ep: {} for ep in needed}
        for ep, k, img in iter_episode_video_frames(root, key, sorted(needed)):
            if k in needed[ep]:
                release[ep][k] = _thumbnail(img)
        for ep in sorted(centres):
            uuid = uuid_of[ep]
            file = aligned_dir / "episodes" / index[uuid].file
            named = column_array(read_table(file), f"camera.{camera}.frame_index", file)
            video_file = next(c.video_file for c in store.record(uuid).cameras if c.name == camera)
            raw = {i: _thumbnail(img) for i, img in
                   raw_video_frames(store.path(uuid, video_file), raw_frames_needed(named, needed[ep])).items()}
            for centre in centres[ep]:
                where = f"{uuid} {camera} frames around {centre}"
                verdict, cost = window_drift(release[ep], raw, named, centre)
                if verdict in reasons:
                    skipped.append(f"{where}: {reasons[verdict]}"
                                   + (f" (named {cost[0]:.2f}, shifted {min(cost[-1], cost[1]):.2f})" if cost else ""))
                    continue
                if verdict == "undecodable":
                    drift.append(f"{where}: not decodable from the release video")
                    continue
                best = min(cost, key=cost.get)
                rows.append({"episode_uuid": uuid, "camera": camera, "centre": centre, "best_shift": best,
                             "cost_named": cost[0], "cost_neighbour": min(cost[-1], cost[1])})
                if verdict == "drift":
                    drift.append(f"{where}: release frames match raw frames shifted by {best:+d} "
                                 f"({cost[best]:.2f}) better than the named ones ({cost[0]:.2f})")
    return drift, skipped, rows


# ----------------------------------------------------------------------------------------------------
# Trace to raw
# ----------------------------------------------------------------------------------------------------


def trace_sample(manifest: ReleaseManifest, dataset, store_root: Path, aligned_dir: Path, episode_position: int = 0,
                 frame: int = 5) -> dict:
    """One release sample back to its raw records: uuid, raw objects (and whether their hashes hold), and
    the raw sent-action row whose command the sample carries."""
    episode = manifest.episodes[episode_position]
    store = RawStore(store_root)
    k = min(frame, episode.n_frames - 1)
    objects = {}
    for name, digest in episode.raw_hashes.items():
        path = object_path(store_root, digest)
        objects[name] = {"path": str(path), "intact": path.exists() and sha256_file(path) == digest}
    cols = read_columns(dataset, ["action", T_EVENT_KEY], episode_index=episode.lerobot_index)
    entry = next(e for e in read_model(aligned_dir / "index.json", AlignedIndex).episodes
                 if e.episode_uuid == episode.episode_uuid)
    source = read_table(aligned_dir / "episodes" / entry.file)
    seq = int(column_array(source, f"{SENT_ACTION_STREAM}.seq")[k])
    raw = read_table(store.path(episode.episode_uuid, f"{SENT_ACTION_STREAM}.parquet"))
    rows = np.flatnonzero(column_array(raw, "seq") == seq)
    raw_row = raw.slice(int(rows[0]), 1).to_pylist()[0] if len(rows) else None
    matches = raw_row is not None and np.array_equal(
        np.asarray([*raw_row["joint_target"], raw_row["gripper_target"]], np.float32), cols["action"][k])
    return {"episode_uuid": episode.episode_uuid, "lerobot_index": episode.lerobot_index, "frame": k,
            "t_event": float(cols[T_EVENT_KEY][k, 0]), "objects": objects, "stream": SENT_ACTION_STREAM,
            "raw_seq": seq, "raw_row": raw_row, "action_matches_raw_row": bool(matches)}


# ----------------------------------------------------------------------------------------------------
# The gate
# ----------------------------------------------------------------------------------------------------


def gate_e(release_dir: Path, aligned_dir: Path, store_root: Path):
    manifest_sha256 = sha256_file(release_dir / "manifest.json")
    manifest = read_model(release_dir / "manifest.json", ReleaseManifest)
    findings = Findings(manifest.episode_uuids)
    index = {e.episode_uuid: e for e in read_model(aligned_dir / "index.json", AlignedIndex).episodes}
    store = RawStore(store_root)
    fps = manifest.fps
    root = release_dir / manifest.dataset_dir
    window = [d / fps for d in OBS_WINDOW]
    chunk = [d / fps for d in ACTION_CHUNK]
    event_window = [d / fps for d in sorted(set(OBS_WINDOW) | set(ACTION_CHUNK))]
    windows = {"observation.state": window, "action": chunk, T_EVENT_KEY: event_window,
               _mask_key(OBSERVATION_STREAM): window, _mask_key(SENT_ACTION_STREAM): chunk}
    dataset = load_dataset(root, manifest.repo_id, delta_timestamps=windows)
    lengths = {e.lerobot_index: e.n_frames for e in manifest.episodes}
    uuid_of = {e.lerobot_index: e.episode_uuid for e in manifest.episodes}
    stored = {int(i): int(n) for i, n in zip(dataset.meta.episodes["episode_index"], dataset.meta.episodes["length"])}
    starts = {int(i): int(s) for i, s in zip(dataset.meta.episodes["episode_index"],
                                             dataset.meta.episodes["dataset_from_index"])}
    findings.check("episode_boundaries", stored == lengths, "episode lengths in metadata equal the manifest",
                   episodes=len(stored))
    episode = manifest.episodes[0]
    source = read_table(aligned_dir / "episodes" / index[episode.episode_uuid].file)
    start = starts[episode.lerobot_index]
    k = min(5, episode.n_frames - 1)
    item = dataset[start + k]
    expected_state = np.hstack([column_array(source, "joint_state.position")[k - 2:k + 1],
                                column_array(source, "gripper_state.width").reshape(-1, 1)[k - 2:k + 1]]).astype(np.float32)
    window_ok = (item["observation.state"].dtype == torch.float32 and tuple(item["observation.state"].shape)
                 == expected_state.shape and np.allclose(item["observation.state"].numpy(), expected_state, atol=1e-6))
    findings.check("window_values", window_ok, "a 3-frame state window equals the aligned source")
    t_ok = np.isclose(float(item[T_EVENT_KEY].reshape(-1)[len(OBS_WINDOW) - 1]), float(column_array(source, "t")[k]),
                      atol=1e-9)
    findings.check("event_time", bool(t_ok), "demogate.t_event survives as the true event time")
    mask = item[_mask_key(OBSERVATION_STREAM)][-1].numpy().reshape(-1)
    expected_mask = np.array([column_array(source, f"joint_state.mask.{m}")[k] for m in MASK_KINDS])
    findings.check("masks", mask.dtype == np.bool_ and np.array_equal(mask, expected_mask),
                   "per-stream masks survive as bool vectors")
    findings.check("task", item["task"] == manifest.task_card["instruction"], "task text comes from the task card")
    pad_item = dataset[start]
    findings.check("window_padding", bool(pad_item["observation.state_is_pad"][:2].all()),
                   "a window before the episode start is marked as padding")
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False)
    batch = next(iter(loader))
    batch_ok = tuple(batch["action"].shape) == (4, len(ACTION_CHUNK), len(manifest.features["action"].names or []))
    findings.check("batch_shapes", batch_ok, "a batch keeps (batch, window, dim) shapes",
                   shape=str(tuple(batch["action"].shape)))

    with tempfile.TemporaryDirectory(prefix="gate_e-export-") as tmp:
        exported_root = export_episode(dataset, root, episode.lerobot_index, Path(tmp) / "export")
        exported = load_dataset(exported_root, manifest.repo_id, delta_timestamps=windows)
        problems = round_trip_differences(dataset, root, episode.lerobot_index, exported, exported_root)
    findings.check("export_round_trip", not problems,
                   "the reloaded episode, exported through the writer and reloaded, keeps every feature's values, "
                   "dtype, shape, timestamps, masks, task and boundaries" + (f": {problems[:5]}" if problems else ""),
                   features=len(dataset.meta.features), differences=len(problems))

    aligned_t = {ep: column_array(read_table(aligned_dir / "episodes" / index[uuid_of[ep]].file), "t")
                 for ep in lengths}
    qa = window_qa(dataset, starts, lengths, aligned_t, fps)
    findings.check("window_event_span", not qa.span_errors,
                   "every sampled window's event times sit at the requested offsets within half a frame"
                   + (f": {qa.span_errors[:3]}" if qa.span_errors else ""),
                   windows=qa.windows, max_offset_error_s_outside_master_gaps=qa.max_offset_error_s,
                   windows_across_master_gaps=len(qa.master_gap_windows))
    findings.check("window_pad_flags", not qa.pad_errors,
                   "padding is flagged exactly where a window leaves its episode"
                   + (f": {qa.pad_errors[:3]}" if qa.pad_errors else ""), windows=qa.windows)
    hold, interp, checked = hold_and_interpolation(dataset, index, store, aligned_dir, uuid_of, lengths)
    findings.check("action_hold", not hold, "the action at each frame is the latest raw sent command, held, "
                   "never interpolated" + (f": {hold[:3]}" if hold else ""), frames=checked)
    findings.check("observation_interpolation", not interp, "observations keep their own resampling method and "
                   "interpolation flags" + (f": {interp[:3]}" if interp else ""), frames=checked)
    drift, skipped, drift_rows = decode_drift(root, dataset, index, store, aligned_dir, uuid_of, lengths)
    compared = len(drift_rows)
    findings.check("decode_drift", not drift and compared > 0,
                   "frames decoded from the release video match the raw frame the aligned table names better than "
                   "its neighbours" + (f": {drift[:3]}" if drift else "")
                   + ("" if compared else ": no sample could be compared"),
                   compared=compared, skipped=len(skipped),
                   min_margin=min((r["cost_neighbour"] - r["cost_named"] for r in drift_rows), default=0.0))

    trace = trace_sample(manifest, dataset, store_root, aligned_dir)
    trace_ok = all(o["intact"] for o in trace["objects"].values()) and trace["action_matches_raw_row"]
    for name, o in trace["objects"].items():
        if not o["intact"]:
            findings.flag(episode.episode_uuid, Verdict.REJECT, "raw_trace_broken", f"{name} not in the raw store")
    findings.check("trace_to_raw", trace_ok, "one sample traces from the manifest to raw objects with matching "
                   "hashes and to the raw sent-action row it carries", files=len(trace["objects"]),
                   raw_seq=trace["raw_seq"])
    for check in findings.checks:
        if not check.passed:
            for uuid in manifest.episode_uuids:
                findings.flag(uuid, Verdict.REJECT, f"release_{check.name}", check.detail)
    tables = {"windows_across_master_gaps": qa.master_gap_windows,
              "decode_drift": drift_rows, "decode_drift_skipped": [{"sample": s} for s in skipped],
              "trace": [json.loads(json.dumps({k: v for k, v in trace.items() if k != "raw_row"}, default=str))],
              # Names the manifest it checked, so publish can refuse a report about another candidate.
              GATE_E_RELEASE_TABLE: [{"version": manifest.version, "manifest_sha256": manifest_sha256}]}
    return findings.report("E", "Release candidate: round trip, batch QA and lineage", tables=tables, must_pass=True)


def main() -> None:
    with atomic_outputs(REPORT, SUMMARY) as (report_path, summary):
        upstream = read_not_applicable(RELEASE)
        if upstream is not None:  # no release candidate: nothing to round-trip, and the report says so
            report = GateReport(gate="E", title="Release candidate: not applicable", checks=[], episodes=[],
                                passed=True, not_applicable=[NotApplicable(item="release_round_trip",
                                                                           reason=upstream.reason)])
        else:
            report = gate_e(RELEASE, ALIGNED, STORE)
        write_gate(report, report_path, summary)
    if not report.passed:
        failed = [c.name for c in report.checks if not c.passed]
        print(f"gate_e: promotion rejected, failed checks: {failed}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    run_stage("gate_e", main)
