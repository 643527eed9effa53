"""Uploads in an S3-compatible bucket (AWS S3, MinIO, Ceph, ...), so every instance of a fleet reads every
upload; a local `service.blobs.BlobStore` is its staging area and read cache (the ``s3`` extra: boto3).

A blob is written to the local store first (hashed on the way, fsynced), then copied to the bucket under
``PREFIX/ab/cdef...`` with its sha256 in the object's metadata, before the upload is acknowledged. Another
instance that needs it downloads it into its own cache, hashing as it goes, and keeps it only if it hashes
to its address (`BlobCorrupt` otherwise); a cached copy is verified again whenever it is fetched.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path
from typing import Any, BinaryIO

from service.blobs import CHUNK, BlobStore, BlobWriter, _verified, write_stream
from service.exceptions import BlobCorrupt

__all__ = ["S3BlobStore", "S3BlobWriter"]


def _missing(exc: Exception) -> bool:
    response = getattr(exc, "response", None) or {}
    return str(response.get("Error", {}).get("Code")) in ("404", "NoSuchKey", "NotFound")


class S3BlobStore:
    """Content-addressed blobs in ``bucket`` under ``prefix``, cached (and staged) in the local ``cache``."""

    def __init__(self, bucket: str, prefix: str, *, cache: BlobStore, client: Any = None,
                 endpoint_url: str | None = None) -> None:
        if client is None:
            import boto3
            from botocore.config import Config

            client = boto3.client("s3", endpoint_url=endpoint_url,
                                  config=Config(connect_timeout=10, read_timeout=60, retries={"mode": "standard"}))
        self.bucket, self.prefix, self.cache, self.client = bucket, prefix.strip("/"), cache, client
        self.root = cache.root

    @classmethod
    def from_url(cls, url: str, *, cache: BlobStore, endpoint_url: str | None = None,
                 client: Any = None) -> S3BlobStore:
        """From ``s3://BUCKET/PREFIX`` (prefix optional)."""
        bucket, _, prefix = url.removeprefix("s3://").partition("/")
        return cls(bucket, prefix, cache=cache, client=client, endpoint_url=endpoint_url)

    def key(self, sha256: str) -> str:
        self.cache.path(sha256)  # validates the digest
        name = f"{sha256[:2]}/{sha256[2:]}"
        return f"{self.prefix}/{name}" if self.prefix else name

    def path(self, sha256: str) -> Path:
        return self.cache.path(sha256)

    def parsed_path(self, sha256: str) -> Path:
        return self.cache.parsed_path(sha256)

    def sweep_partial(self, *, min_age_s: float = 0.0) -> int:
        return self.cache.sweep_partial(min_age_s=min_age_s)

    def writer(self, *, limit: int) -> S3BlobWriter:
        return S3BlobWriter(self, self.cache.writer(limit=limit))

    def put_stream(self, stream: BinaryIO, *, limit: int, chunk: int = CHUNK) -> tuple[str, int]:
        return write_stream(self.writer(limit=limit), stream, chunk)

    def put_bytes(self, data: bytes) -> str:
        import io

        return self.put_stream(io.BytesIO(data), limit=len(data) + 1)[0]

    def upload(self, sha256: str) -> None:
        """Copy the locally stored blob to the bucket (again, if it is there: its age is then the upload's)."""
        self.client.upload_file(str(self.cache.path(sha256)), self.bucket, self.key(sha256),
                                ExtraArgs={"Metadata": {"sha256": sha256}})

    def fetch(self, sha256: str) -> Path:
        path = self.cache.path(sha256)
        if path.exists():
            try:
                return self.cache.fetch(sha256)
            except BlobCorrupt:
                path.unlink(missing_ok=True)  # a damaged cached copy: the bucket's is the reference
            except FileNotFoundError:
                pass
        return self._download(sha256)

    def _download(self, sha256: str) -> Path:
        try:
            body = self.client.get_object(Bucket=self.bucket, Key=self.key(sha256))["Body"]
        except Exception as exc:
            if _missing(exc):
                raise FileNotFoundError(f"no upload {sha256[:12]}... in s3://{self.bucket}/{self.prefix}") from None
            raise
        target = self.cache.path(sha256)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".download-")
        digest = hashlib.sha256()
        try:
            with os.fdopen(fd, "wb") as f:
                for block in iter(lambda: body.read(CHUNK), b""):
                    digest.update(block)
                    f.write(block)
            _verified(sha256, digest.hexdigest(), f"s3://{self.bucket}/{self.key(sha256)}")
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return target

    def read(self, sha256: str) -> bytes:
        return self.fetch(sha256).read_bytes()

    def age_s(self, sha256: str) -> float | None:
        """Seconds since the blob was last written to the bucket, or None if it is not there."""
        try:
            head = self.client.head_object(Bucket=self.bucket, Key=self.key(sha256))
        except Exception as exc:
            if _missing(exc):
                return None
            raise
        return time.time() - head["LastModified"].timestamp()

    def delete(self, sha256: str) -> None:
        self.client.delete_object(Bucket=self.bucket, Key=self.key(sha256))
        self.cache.delete(sha256)


class S3BlobWriter:
    """A blob being written: to the local store, then (`commit`) to the bucket; `abort` leaves nothing."""

    def __init__(self, store: S3BlobStore, local: BlobWriter) -> None:
        self._store, self._local = store, local

    @property
    def size(self) -> int:
        return self._local.size

    def write(self, data: bytes | memoryview) -> None:
        self._local.write(data)

    def commit(self) -> tuple[str, int]:
        """Store the blob durably in the bucket; return (sha256, size)."""
        sha, size = self._local.commit()
        self._store.upload(sha)
        return sha, size

    def abort(self) -> None:
        self._local.abort()
