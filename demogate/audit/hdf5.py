"""A directory of seed-001 HDF5 episodes read for the per-episode checks, with the importer's own readers.

The layout is checked by ``demogate.importers.hdf5_seed001`` (the same rules an ingest applies); only the
numbers the per-episode checks need are read: the actual pose and gripper as the state, the targets as the
action, the frame timestamps. A file that breaks the layout becomes a finding naming it and its field.
Nothing is converted or written.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from demogate.audit.checks import ACTION, STATE, STATE_KIND_KEY
from demogate.audit.dataset import AuditDataset, Episode
from demogate.errors import InputError
from demogate.importers.hdf5_seed001 import (
    SUFFIXES,
    TIMESTAMP_SCALE,
    check_layout,
    read_metadata,
)

FORMAT = "hdf5_seed001"
STATE_PARTS = ("observations/robot_current", "observations/gripper_current")
ACTION_PARTS = ("actions/robot_target", "actions/gripper_target")
STATE_NAMES = ["x", "y", "z", "rx", "ry", "rz", "gripper"]


def is_hdf5_directory(root: Path) -> bool:
    return root.is_dir() and not (root / "meta").is_dir() and any(
        p.suffix.lower() in SUFFIXES for p in root.iterdir() if p.is_file())


def _columns(h5: h5py.File, names: tuple[str, ...]) -> np.ndarray:
    return np.concatenate([np.asarray(h5[n], np.float64).reshape(h5[n].shape[0], -1) for n in names], axis=1)


def _timestamp_scale(raw_steps: np.ndarray, fps: float | None) -> float:
    """Seconds per timestamp unit: the unit (s, ms, ns) whose median step is nearest the declared period."""
    if fps is None or not len(raw_steps):
        return 1.0
    median = float(np.median(raw_steps))
    return min(TIMESTAMP_SCALE.values(), key=lambda scale: abs(np.log(max(median * scale, 1e-12) * fps)))


def load_hdf5(root: str | Path) -> AuditDataset:
    root = Path(root)
    ds = AuditDataset(root=root, format=FORMAT)
    files = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
    declared_fps: list[float] = []
    raw: dict[int, tuple[str, np.ndarray, np.ndarray, np.ndarray]] = {}
    for index, file in enumerate(files):
        try:
            with h5py.File(file, "r") as h5:
                check_layout(h5, file)
                fps = read_metadata(h5).get("metadata/fps")
                if isinstance(fps, (int, float)) and fps > 0:
                    declared_fps.append(float(fps))
                raw[index] = (ds.rel(file), np.asarray(h5["timestamps"], np.float64), _columns(h5, STATE_PARTS),
                              _columns(h5, ACTION_PARTS))
        except InputError as exc:
            location = f"{exc.file}: {exc.field}: " if exc.field else f"{exc.file}: "
            ds.note("structure.hdf5_layout", file, str(exc).removeprefix(location), feature=exc.field)
        except OSError as exc:
            ds.note("structure.hdf5_unreadable", file, f"unreadable HDF5 ({exc})")
    fps = float(np.median(declared_fps)) if declared_fps else None
    steps = np.concatenate([np.diff(t) for _, t, _, _ in raw.values()]) if raw else np.empty(0)
    if fps is None and len(steps):
        fps = 1.0 / float(np.median(steps))  # no declared rate: the median step is the best estimate
    scale = _timestamp_scale(steps, fps)
    ds.info = {"codebase_version": FORMAT, "fps": fps, STATE_KIND_KEY: "end-effector poses",
               "features": {STATE: {"dtype": "float64", "shape": [7], "names": STATE_NAMES},
                            ACTION: {"dtype": "float64", "shape": [7], "names": STATE_NAMES}}}
    for index, (rel, t, state, action) in raw.items():
        ds.episodes[index] = Episode(index=index, data_file=rel, frame_index=None, global_index=None,
                                     timestamp=(t - t[0]) * scale, task_index=None,
                                     features={STATE: state, ACTION: action})
    ds.data_files = [ds.rel(f) for f in files]
    if not files:
        ds.note("structure.data_missing", root, f"no HDF5 episode ({', '.join(SUFFIXES)})")
    return ds
