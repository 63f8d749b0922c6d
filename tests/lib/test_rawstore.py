"""The raw store's writer: concurrent tasks storing objects at once leave only whole, read-only objects."""

import multiprocessing as mp
import os
import stat

import pytest

from demogate.errors import InputError
from demogate.io import sha256_file
from demogate.rawstore import object_path, put_object

WRITERS = 4
ROUNDS = 30


def _sources(directory, n: int) -> list:
    """``n`` files of distinct content, large enough that a copy is not one write."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        path = directory / f"source_{i}.bin"
        path.write_bytes(bytes([i]) * 300_000 + os.urandom(64))
        paths.append(path)
    return paths


def _store_all(stores, sources, digests, barrier) -> None:
    """One writer: every round, all writers store the same objects (and one of their own) at once, into a
    store where none of them exists yet."""
    try:
        for store in stores:
            barrier.wait(timeout=60)
            for source, digest in zip(sources, digests):
                put_object(store, source, digest)
    except BaseException:
        barrier.abort()  # the others stop at their next wait instead of waiting for this one
        raise


def test_concurrent_writers_of_the_same_and_different_objects(tmp_path):
    shared = _sources(tmp_path / "shared", 3)
    own = [_sources(tmp_path / f"own_{w}", 1)[0] for w in range(WRITERS)]
    stores = [tmp_path / f"store_{i}" for i in range(ROUNDS)]
    context = mp.get_context("forkserver")
    barrier = context.Barrier(WRITERS)
    writers = []
    for w in range(WRITERS):
        sources = shared + [own[w]]
        digests = [sha256_file(p) for p in sources]
        writers.append(context.Process(target=_store_all, args=(stores, sources, digests, barrier)))
    for p in writers:
        p.start()
    for p in writers:
        p.join(timeout=300)
    assert [p.exitcode for p in writers] == [0] * WRITERS
    digests = [sha256_file(p) for p in shared + own]
    for store in stores:
        stored = sorted(p for p in (store / "objects").rglob("*") if p.is_file())
        assert stored == sorted(object_path(store, d) for d in digests)  # no temporary file left behind
        for path in stored:
            assert sha256_file(path) == path.name
            assert not os.stat(path).st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)


def test_a_failed_copy_leaves_no_object_and_no_temporary_file(tmp_path):
    store = tmp_path / "store"
    with pytest.raises(FileNotFoundError):
        put_object(store, tmp_path / "absent.bin", "ab" * 32)
    assert [p for p in (store / "objects").rglob("*") if p.is_file()] == []


def test_an_existing_object_that_no_longer_matches_its_hash_is_an_error(tmp_path):
    source = _sources(tmp_path / "src", 1)[0]
    digest = sha256_file(source)
    store = tmp_path / "store"
    target = put_object(store, source, digest)
    assert put_object(store, source, digest) == target  # the quiet case: the same content again
    target.chmod(0o644)
    target.write_bytes(b"altered")
    with pytest.raises(InputError, match=f"does not match its content hash {digest}"):
        put_object(store, source, digest)
