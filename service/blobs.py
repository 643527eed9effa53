"""Content-addressed blob stores for uploads: files named by their sha256 (no path from a request ever
reaches the filesystem), written atomically in chunks and made durable before they are acknowledged.

`Blobs` is the interface the service uses; `BlobStore` (a local directory, the default) and
`service.s3blobs.S3BlobStore` (an S3-compatible bucket shared by a fleet, with a local cache) implement it.
Whatever the store, what is read is checked against its address: `Blobs.fetch` and `Blobs.read` raise
`BlobCorrupt` when the bytes do not hash to the sha256 they are stored under.
"""

from __future__ import annotations

import hashlib
import io
import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Protocol

from service.exceptions import BlobCorrupt, UploadTooLarge

if TYPE_CHECKING:
    from service.settings import Settings

__all__ = ["BlobCorrupt", "BlobStore", "BlobWriter", "Blobs", "UploadTooLarge", "file_sha256", "open_blob_store",
           "write_stream"]

CHUNK = 1 << 20


class Blobs(Protocol):
    """What the routes, the engine and the janitor need from a blob store."""

    def path(self, sha256: str) -> Path:
        """Where the blob is (or would be) on this host; no I/O (`fetch` makes sure it is there, verified)."""
        ...

    def fetch(self, sha256: str) -> Path:
        """A local file holding the blob, its content verified against ``sha256`` (`BlobCorrupt` if it does
        not match, FileNotFoundError if there is no such blob)."""
        ...

    def writer(self, *, limit: int) -> BlobWriter: ...
    def put_stream(self, stream: BinaryIO, *, limit: int, chunk: int = CHUNK) -> tuple[str, int]: ...
    def put_bytes(self, data: bytes) -> str: ...
    def read(self, sha256: str) -> bytes:
        """The blob's bytes, verified like `fetch`."""
        ...

    def parsed_path(self, sha256: str) -> Path: ...
    def age_s(self, sha256: str) -> float | None: ...
    def delete(self, sha256: str) -> None: ...
    def sweep_partial(self, *, min_age_s: float = 0.0) -> int: ...


def open_blob_store(settings: Settings) -> Blobs:
    """The service's blob store: the bucket of ``blob_url`` (``s3://BUCKET/PREFIX``) cached in the data
    directory, else the data directory's own ``blobs/``."""
    local = BlobStore(settings.data_dir / "blobs")
    if settings.blob_url:
        from service.s3blobs import S3BlobStore

        return S3BlobStore.from_url(settings.blob_url, cache=local, endpoint_url=settings.s3_endpoint_url)
    return local


def file_sha256(path: Path) -> str:
    """The sha256 of a file's content (hex), read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(CHUNK):
            digest.update(block)
    return digest.hexdigest()


def write_stream(writer: Any, stream: BinaryIO, chunk: int = CHUNK) -> tuple[str, int]:
    """Copy ``stream`` into a blob writer in chunks and commit it: (sha256, size); the writer is aborted on any
    error (a client gone, a size over the limit), so nothing half-written is stored."""
    try:
        while block := stream.read(chunk):
            writer.write(block)
    except BaseException:
        writer.abort()
        raise
    return writer.commit()


def _verified(sha256: str, data_sha256: str, where: str) -> None:
    if data_sha256 != sha256:
        raise BlobCorrupt(f"stored upload {sha256[:12]}... is corrupt: its content hashes to {data_sha256[:12]}... "
                          f"({where}); send the file again")


class BlobStore:
    """Content-addressed files under ``root``: ``ab/cdef...`` by sha256, written atomically in chunks."""

    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def path(self, sha256: str) -> Path:
        if len(sha256) != 64 or any(c not in "0123456789abcdef" for c in sha256):
            raise ValueError("not a sha256 digest")
        return self.root / sha256[:2] / sha256[2:]

    def sweep_partial(self, *, min_age_s: float = 0.0) -> int:
        """Remove the temporary files of uploads (and downloads) a killed process left half-written, last written
        at least ``min_age_s`` ago; return how many. With 0, only safe while no upload runs (at
        start-up, under the data directory's lock); instances sharing the store give an age no live
        request reaches."""
        cutoff = time.time() - min_age_s
        partial = [*self.root.glob(".upload-*"), *self.root.glob(".download-*")]  # .download-: service.s3blobs
        stale = [path for path in partial if min_age_s <= 0 or _mtime(path) < cutoff]
        for path in stale:
            path.unlink(missing_ok=True)
        return len(stale)

    def writer(self, *, limit: int) -> BlobWriter:
        """A new blob, written piece by piece (`BlobWriter.write`) and stored by `BlobWriter.commit`."""
        return BlobWriter(self, limit)

    def put_stream(self, stream: BinaryIO, *, limit: int, chunk: int = CHUNK) -> tuple[str, int]:
        """Copy a stream into the store in chunks; return (sha256, size). Raise `UploadTooLarge` past ``limit``."""
        return write_stream(self.writer(limit=limit), stream, chunk)

    def put_bytes(self, data: bytes) -> str:
        return self.put_stream(io.BytesIO(data), limit=len(data) + 1)[0]

    def read(self, sha256: str) -> bytes:
        data = self.path(sha256).read_bytes()
        _verified(sha256, hashlib.sha256(data).hexdigest(), str(self.root))
        return data

    def fetch(self, sha256: str) -> Path:
        path = self.path(sha256)
        _verified(sha256, file_sha256(path), str(self.root))
        return path

    def parsed_path(self, sha256: str) -> Path:
        """Where the records parsed out of a blob are kept while its job may run again (`service.parsed`)."""
        self.path(sha256)  # validates the digest
        return self.root / "parsed" / f"{sha256}.npz"

    def age_s(self, sha256: str) -> float | None:
        """Seconds since the blob was last written, or None if it is absent."""
        try:
            return time.time() - self.path(sha256).stat().st_mtime
        except FileNotFoundError:
            return None

    def delete(self, sha256: str) -> None:
        self.path(sha256).unlink(missing_ok=True)
        self.parsed_path(sha256).unlink(missing_ok=True)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except FileNotFoundError:  # finished (renamed) or removed meanwhile
        return float("inf")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class BlobWriter:
    """One blob being written: hashed and written in one pass to a temporary file in the store, then
    (`commit`) synced and renamed to its content address; `abort` removes it. Not thread-safe."""

    def __init__(self, store: BlobStore, limit: int) -> None:
        self._store, self._limit = store, limit
        self._digest = hashlib.sha256()
        self.size = 0
        fd, self._tmp = tempfile.mkstemp(dir=store.root, prefix=".upload-")
        self._file: BinaryIO | None = os.fdopen(fd, "wb")

    def write(self, data: bytes | memoryview) -> None:
        if self._file is None:
            raise ValueError("the blob is already committed or aborted")
        self.size += len(data)
        if self.size > self._limit:
            raise UploadTooLarge(f"upload larger than the limit of {self._limit} bytes")
        self._digest.update(data)
        self._file.write(data)

    def commit(self) -> tuple[str, int]:
        """Make the blob durable (fsync) under its sha256; return (sha256, size)."""
        if self._file is None:
            raise ValueError("the blob is already committed or aborted")
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None
            sha = self._digest.hexdigest()
            target = self._store.path(sha)
            if not target.parent.exists():
                target.parent.mkdir(exist_ok=True)
                _fsync_dir(self._store.root)
            os.replace(self._tmp, target)
            _fsync_dir(target.parent)  # the rename itself must survive a power loss
            return sha, self.size
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        Path(self._tmp).unlink(missing_ok=True)
