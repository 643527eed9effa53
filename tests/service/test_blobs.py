"""The blob stores behind one interface: the local directory and an S3-compatible bucket (moto's in-process
S3): content-addressed round trips, checksums verified on every read, a second instance reading through
the bucket what the first stored, and the service diagnosing a batch whose uploads live in the bucket."""

from __future__ import annotations

import hashlib

import pytest

from service.blobs import BlobStore
from service.exceptions import BlobCorrupt

BUCKET = "couplingdx-test"


@pytest.fixture
def s3():
    """A boto3 S3 client on moto's in-process S3, with the test bucket."""
    moto = pytest.importorskip("moto", reason="moto is not installed (pip install -e '.[test]')")
    boto3 = pytest.importorskip("boto3")
    with moto.mock_aws():
        client = boto3.client("s3", region_name="us-east-1", aws_access_key_id="test",
                              aws_secret_access_key="test")
        client.create_bucket(Bucket=BUCKET)
        yield client


@pytest.fixture(params=["local", "s3"])
def open_store(request, tmp_path):
    """``open_store(name)``: a blob store; for S3 every name is another instance (its own cache) on one bucket,
    locally every name is the same directory."""
    if request.param == "local":
        return lambda name="a": BlobStore(tmp_path / "blobs")
    from service.s3blobs import S3BlobStore

    client = request.getfixturevalue("s3")
    return lambda name="a": S3BlobStore.from_url(f"s3://{BUCKET}/uploads", cache=BlobStore(tmp_path / name),
                                                 client=client)


def test_a_blob_is_stored_under_its_sha256_and_read_back_verified(open_store):
    store = open_store()
    data = b"vibration" * 1000
    sha = store.put_bytes(data)
    assert sha == hashlib.sha256(data).hexdigest()
    assert store.read(sha) == data and store.fetch(sha).read_bytes() == data
    assert 0 <= store.age_s(sha) < 60
    store.delete(sha)
    assert store.age_s(sha) is None
    with pytest.raises(FileNotFoundError):
        store.fetch(sha)


def test_what_one_instance_stores_another_reads(open_store):
    sha = open_store("a").put_bytes(b"recorded on instance a")
    other = open_store("b")
    assert other.read(sha) == b"recorded on instance a" and other.fetch(sha).exists()


def test_a_local_copy_that_does_not_match_its_address_is_never_used(open_store):
    store = open_store()
    sha = store.put_bytes(b"the real recording")
    store.path(sha).write_bytes(b"damaged on disk")
    if isinstance(store, BlobStore):  # nothing else to read: the damage is reported
        with pytest.raises(BlobCorrupt, match="corrupt"):
            store.fetch(sha)
    else:  # the bucket's copy is the reference: fetched again, verified
        assert store.read(sha) == b"the real recording"


def test_a_corrupt_object_in_the_bucket_is_refused(tmp_path, s3):
    from service.s3blobs import S3BlobStore

    store = S3BlobStore(BUCKET, "", cache=BlobStore(tmp_path / "a"), client=s3)
    sha = store.put_bytes(b"the real recording")
    s3.put_object(Bucket=BUCKET, Key=store.key(sha), Body=b"overwritten in the bucket")
    reader = S3BlobStore(BUCKET, "", cache=BlobStore(tmp_path / "b"), client=s3)  # no cached copy
    with pytest.raises(BlobCorrupt, match="hashes to"):
        reader.fetch(sha)
    assert not reader.path(sha).exists() and not list(reader.root.glob(".download-*"))  # nothing kept


def test_an_aborted_write_leaves_nothing_in_the_store(open_store):
    store = open_store()
    writer = store.writer(limit=100)
    writer.write(b"half a file")
    writer.abort()
    assert not list(store.root.rglob("*.*")) and not [p for p in store.root.rglob("*") if p.is_file()]


def test_the_blob_url_setting_is_checked():
    from pydantic import ValidationError

    from service.settings import Settings

    assert Settings(blob_url="s3://bucket/prefix").blob_url == "s3://bucket/prefix"
    assert Settings(blob_url="").blob_url is None
    for bad in ("bucket/prefix", "s3://", "s3:///x", "file:///tmp"):
        with pytest.raises(ValidationError, match="must be s3://BUCKET"):
            Settings(blob_url=bad)


def test_the_service_diagnoses_a_batch_whose_uploads_live_in_the_bucket(tmp_path, s3):
    from fastapi.testclient import TestClient

    from service.app import create_app
    from tests.service.conftest import make_settings, mcap_bytes, record, wait_ready
    from tests.service.test_app import _wait_batch

    settings = make_settings(tmp_path, blob_url=f"s3://{BUCKET}/fleet")
    files = [("files", (f"r{k}.mcap", mcap_bytes(record(seed=k, duration_s=0.5)), "application/octet-stream"))
             for k in range(2)]
    with TestClient(create_app(settings)) as client:
        wait_ready(client)
        batch = client.post("/v1/batches", files=files).json()
        state = _wait_batch(client, batch)
    assert state["status"] == "done" and state["files_done"] == 2
    keys = sorted(o["Key"] for o in s3.list_objects_v2(Bucket=BUCKET, Prefix="fleet/")["Contents"])
    shas = sorted(hashlib.sha256(body).hexdigest() for _, (_, body, _) in files)
    assert keys == [f"fleet/{sha[:2]}/{sha[2:]}" for sha in shas]
