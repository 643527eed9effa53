"""Multipart uploads streamed into the blob store: contents and checksums, chunking, and every failure
leaving no half-written file behind."""

from __future__ import annotations

import asyncio
import hashlib

import httpx
import pytest

from diagnostics.errors import RecordFormatError
from service.storage import BlobStore, UploadTooLarge
from service.uploads import receive_multipart


def _multipart(files, data=None) -> tuple[str, bytes]:
    request = httpx.Request("POST", "http://x/", files=files, data=data)
    return request.headers["content-type"], request.read()


async def _chunks(body: bytes, size: int):
    for k in range(0, len(body), size):
        yield body[k : k + size]


def _receive(blobs, content_type, body, chunk=65536, **kw):
    kw = {"file_fields": ("files",), "text_fields": ("machine_id",), "max_files": 10, "max_file_bytes": 1 << 20,
          **kw}
    return asyncio.run(receive_multipart(content_type, _chunks(body, chunk), blobs, **kw))


def _leftovers(blobs: BlobStore) -> list[str]:
    return sorted(p.name for p in blobs.root.rglob("*") if p.is_file())


@pytest.mark.parametrize("chunk", [7, 1000, 1 << 20])
def test_files_are_stored_under_their_sha256_in_order_whatever_the_chunking(tmp_path, rng, chunk):
    blobs = BlobStore(tmp_path / "blobs")
    contents = [rng.bytes(n) for n in (0, 1, 5000, 70_001)]
    ctype, body = _multipart([("files", (f"f{k}.mcap", c, "application/octet-stream"))
                              for k, c in enumerate(contents)], data={"machine_id": "k101"})
    files, fields = _receive(blobs, ctype, body, chunk=chunk)
    assert fields == {"machine_id": "k101"}
    assert [f.filename for f in files] == ["f0.mcap", "f1.mcap", "f2.mcap", "f3.mcap"]
    for f, c in zip(files, contents, strict=True):
        assert f.sha256 == hashlib.sha256(c).hexdigest() and f.size == len(c)
        assert blobs.read(f.sha256) == c
    assert not [name for name in _leftovers(blobs) if name.startswith(".upload-")]


def test_a_body_cut_off_mid_file_leaves_nothing_half_written(tmp_path, rng):
    blobs = BlobStore(tmp_path / "blobs")
    first, second = rng.bytes(3000), rng.bytes(50_000)
    ctype, body = _multipart([("files", ("a", first)), ("files", ("b", second))])
    with pytest.raises(RecordFormatError, match="ends before its closing boundary"):
        _receive(blobs, ctype, body[: len(body) - 20_000], chunk=4096)
    # the complete first file may stay (content-addressed); nothing of the second does
    assert all(not name.startswith(".upload-") for name in _leftovers(blobs))
    assert len(_leftovers(blobs)) <= 1


def test_a_file_over_the_limit_is_413_and_removed(tmp_path, rng):
    blobs = BlobStore(tmp_path / "blobs")
    ctype, body = _multipart([("files", ("big", rng.bytes(5000)))])
    with pytest.raises(UploadTooLarge, match="limit of 4000 bytes"):
        _receive(blobs, ctype, body, max_file_bytes=4000)
    assert _leftovers(blobs) == []


@pytest.mark.parametrize(("files", "data", "kw", "match"), [
    ([("files", ("a", b"1")), ("files", ("b", b"2"))], None, {"max_files": 1}, "more than 1 files"),
    ([("other", ("a", b"1"))], None, {}, "unexpected multipart field 'other'"),
    ([("files", ("a", b"1"))], {"machine_id": "x" * 5000}, {}, "longer than 4096 bytes"),
])
def test_form_violations_are_clear_errors(tmp_path, files, data, kw, match):
    blobs = BlobStore(tmp_path / "blobs")
    ctype, body = _multipart(files, data)
    with pytest.raises(RecordFormatError, match=match):
        _receive(blobs, ctype, body, **kw)
    assert not [name for name in _leftovers(blobs) if name.startswith(".upload-")]


@pytest.mark.parametrize(("ctype", "body", "match"), [
    ("application/json", b"{}", "multipart/form-data"),
    ("multipart/form-data", b"--x\r\n", "with a boundary"),
    ("multipart/form-data; boundary=x", b"garbage without any boundary", "malformed multipart|closing boundary"),
    ("multipart/form-data; boundary=x", b"--x\r\nContent-Disposition: form-data\r\n\r\n1\r\n--x--\r\n",
     "no Content-Disposition name"),
])
def test_malformed_bodies_are_clear_errors(tmp_path, ctype, body, match):
    with pytest.raises(RecordFormatError, match=match):
        _receive(BlobStore(tmp_path / "blobs"), ctype, body)


def test_the_batch_route_answers_a_form_without_files_with_a_reason(client):
    ctype, body = _multipart([("files", ("a", b"1"))], {"machine_id": "paper"})
    only_text = body.replace(b'name="files"; filename="a"', b'name="machine_id"')  # a second text part, no file
    r = client.post("/v1/batches", content=only_text, headers={"content-type": ctype})
    assert r.status_code == 422 and "given twice" in r.json()["detail"]
    body = b'--b\r\nContent-Disposition: form-data; name="machine_id"\r\n\r\npaper\r\n--b--\r\n'
    r = client.post("/v1/batches", content=body, headers={"content-type": "multipart/form-data; boundary=b"})
    assert r.status_code == 422 and "the batch has no files" in r.json()["detail"]


def test_an_endless_batch_upload_is_413_and_leaves_no_partial_file(tmp_path):
    from fastapi.testclient import TestClient

    from service.app import create_app
    from tests.service.conftest import make_settings

    with TestClient(create_app(make_settings(tmp_path, max_upload_bytes=200_000))) as c:
        head = b'--b\r\nContent-Disposition: form-data; name="files"; filename="f"\r\n\r\n'

        def body():
            yield head
            for _ in range(100):
                yield b"z" * 10_000  # never closes the part

        r = c.post("/v1/batches", content=body(), headers={"content-type": "multipart/form-data; boundary=b"})
        assert r.status_code == 413 and "limit" in r.json()["detail"]
        uploads = c.app.state.engine.blobs.root
        assert not [p for p in uploads.rglob("*") if p.is_file()]


def test_partial_uploads_left_by_a_killed_process_are_swept(tmp_path):
    blobs = BlobStore(tmp_path / "blobs")
    kept = blobs.put_bytes(b"complete")
    writer = blobs.writer(limit=100)
    writer.write(b"half")  # then the process dies: the temporary file stays
    assert blobs.sweep_partial() == 1
    assert _leftovers(blobs) == [kept[2:]] and blobs.read(kept) == b"complete"
