"""What every stage entry point shares: params loading, error reporting, atomic outputs.

A stage module keeps a pure core function and a thin ``main``; ``run_stage`` turns
bad input into one line naming the file and field and a non-zero exit, and
``atomic_outputs`` makes sure a failing stage leaves existing artifacts untouched.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import sys
import tempfile
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from demogate.errors import InputError
from schemas.common import NOT_APPLICABLE_FILE, StageNotApplicable

PARAMS_FILE = "params.yaml"
EXIT_BAD_INPUT = 2

M = TypeVar("M", bound=BaseModel)


def read_params(path: str | Path = PARAMS_FILE) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "params file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping at the top level")
    return data


def validation_error(file: str | Path, exc: ValidationError, prefix: str = "") -> InputError:
    """Turn the first pydantic error into an InputError that names the dotted field."""
    first = exc.errors()[0]
    field = ".".join(str(p) for p in (prefix, *first["loc"]) if p != "")
    return InputError(file, f"{first['msg']} (got {first.get('input')!r})"[:400], field=field or None)


def load_params(model: type[M], path: str | Path = PARAMS_FILE) -> M:
    """Validate only the sections named by ``model``'s fields; other sections belong to other stages."""
    data = read_params(path)
    sections = {}
    for name in model.model_fields:
        if name not in data:
            raise InputError(path, "section missing", field=name)
        sections[name] = data[name]
    try:
        return model.model_validate(sections)
    except ValidationError as exc:
        raise validation_error(path, exc) from exc


@contextlib.contextmanager
def atomic_outputs(*targets: str | Path) -> Iterator[list[Path]]:
    """Yield temporary paths that replace ``targets`` only if the block succeeds.

    Directories and files are both supported: the caller writes into the yielded
    path as if it were the target. On any exception the targets are not touched.
    What a killed earlier run left staged beside them is removed first (``remove_stale_staging``).
    """
    targets = [Path(t) for t in targets]
    remove_stale_staging(*targets)
    staging, created = [], []
    for target in targets:
        missing = [p for p in reversed(target.parents) if not p.exists()]
        target.parent.mkdir(parents=True, exist_ok=True)
        created.extend(missing)
        tmp_root = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
        staging.append(tmp_root / target.name)
    try:
        yield staging
    except BaseException:
        for tmp in staging:
            force_rmtree(tmp.parent)
        for directory in reversed(created):  # leave no trace of a failed run, not even empty folders
            with contextlib.suppress(OSError):
                directory.rmdir()
        raise
    for target, tmp in zip(targets, staging):
        if not tmp.exists():
            force_rmtree(tmp.parent)
            raise RuntimeError(f"stage did not write its output {target}")
    for target, tmp in zip(targets, staging):
        if target.exists() or target.is_symlink():
            old = target.with_name(f".{target.name}.old")
            force_rmtree(old)
            os.replace(target, old)
            os.replace(tmp, target)
            force_rmtree(old)
        else:
            os.replace(tmp, target)
        force_rmtree(tmp.parent)


def remove_stale_staging(*targets: str | Path) -> list[Path]:
    """Remove the temporary siblings (``.<name>.*``) a killed run of ``atomic_outputs`` left beside ``targets``.

    A SIGKILL skips every cleanup; the next run calls this before staging its own outputs. The targets
    themselves are never touched: each is either the previous complete output or absent.
    """
    removed = []
    for target in map(Path, targets):
        if target.parent.is_dir():
            for stale in sorted(target.parent.glob(f".{glob.escape(target.name)}.*")):
                force_rmtree(stale)
                removed.append(stale)
    return removed


def force_rmtree(path: Path) -> None:
    """Remove a tree even where files are read-only (the immutable raw store)."""
    if not path.exists() and not path.is_symlink():
        return
    if path.is_file() or path.is_symlink():
        path.unlink()
        return

    def _onerror(func, p, _exc):
        os.chmod(p, 0o700)
        parent = os.path.dirname(p)
        os.chmod(parent, 0o700)
        func(p)

    for root, dirs, _files in os.walk(path):
        for d in dirs:
            with contextlib.suppress(OSError):
                os.chmod(os.path.join(root, d), 0o700)
    shutil.rmtree(path, onexc=_onerror)


def run_stage(name: str, main: Callable[[], None]) -> None:
    """Run a stage's main; bad input exits 2 with one line naming file and field."""
    try:
        main()
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    except ValidationError as exc:
        print(f"{name}: error: {validation_error('<model>', exc)}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    except Exception:
        traceback.print_exc()
        sys.exit(1)


def progress(stage: str, done: int, total: int, what: str = "") -> None:
    """One line per unit of work on stderr: DVC shows it live, logs stay greppable."""
    print(f"[{stage}] {done}/{total} {what}".rstrip(), file=sys.stderr, flush=True)


def write_not_applicable(out_dir: Path, stage: str, reason: str, cause: str) -> StageNotApplicable:
    """Mark a stage's output directory as intentionally empty (see ``schemas.common.StageNotApplicable``)."""
    record = StageNotApplicable(stage=stage, reason=reason, cause=cause)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / NOT_APPLICABLE_FILE).write_text(record.model_dump_json(indent=2) + "\n")
    print(f"{stage}: not applicable: {reason}", file=sys.stderr)
    return record


def read_not_applicable(directory: Path) -> StageNotApplicable | None:
    """The record an upstream stage left instead of its output, or None where it produced one."""
    path = Path(directory) / NOT_APPLICABLE_FILE
    if not path.is_file():
        return None
    try:
        return StageNotApplicable.model_validate_json(path.read_text())
    except ValidationError as exc:
        raise validation_error(path, exc) from exc
