"""Reading and writing contracts and tables, with errors that name the file and field."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TypeVar

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, ValidationError

from demogate.errors import InputError

M = TypeVar("M", bound=BaseModel)


def write_model(path: str | Path, model: BaseModel) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(model.model_dump_json(indent=2) + "\n")


def read_json(path: str | Path):
    """Parsed JSON, or an InputError naming the file when it is absent or not JSON."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON ({exc})") from exc


def read_model(path: str | Path, model: type[M]) -> M:
    path = Path(path)
    data = read_json(path)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        from demogate.stage import validation_error

        raise validation_error(path, exc) from exc


def write_json(path: str | Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def sha256_json(data) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


def read_tree(root: str | Path) -> dict[str, bytes]:
    """Every file under ``root``: its path relative to ``root`` (POSIX) -> its bytes. A directory a worker wrote
    in its own scratch space travels back to the stage this way, whatever machine ran it."""
    root = Path(root)
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def write_tree(root: str | Path, files: dict[str, bytes]) -> Path:
    """Write what :func:`read_tree` read under ``root`` (which must not exist yet); returns ``root``."""
    root = Path(root)
    root.mkdir(parents=True)
    for rel, data in files.items():
        path = root / rel
        if root.resolve() not in path.resolve().parents:
            raise ValueError(f"{root}: {rel!r} lies outside the tree")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root


def table_from_columns(columns: dict[str, np.ndarray]) -> pa.Table:
    """Vectors become fixed-size lists so width is part of the stored type."""
    arrays = {}
    for name, values in columns.items():
        values = np.asarray(values)
        if values.ndim == 2:
            flat = pa.array(values.reshape(-1))
            arrays[name] = pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
        elif values.dtype.kind in "US" or values.dtype == object:
            arrays[name] = pa.array(values.astype(str).tolist(), type=pa.string())
        else:
            arrays[name] = pa.array(values)
    return pa.table(arrays)


def write_table(path: str | Path, columns: dict[str, np.ndarray]) -> None:
    pq.write_table(table_from_columns(columns), path, compression="zstd")


def column_array(table: pa.Table, name: str, file: str | Path = "<table>") -> np.ndarray:
    if name not in table.column_names:
        raise InputError(file, "column missing", field=name)
    column = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(column.type):
        width = column.type.list_size
        return column.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)
    if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
        return np.asarray(column.to_pylist(), dtype=object)
    return column.to_numpy(zero_copy_only=False)


def read_table(path: str | Path) -> pa.Table:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError(path, f"unreadable Parquet ({exc})") from exc
