"""Multipart uploads streamed straight into the blob store: python-multipart parses the request body as
it arrives, and each file part is hashed and written in the same pass (no spooled copy to read back).

The parser runs on the event loop and only copies each file's bytes into a buffer; hashing and writing
run in a thread, a megabyte at a time and one piece per file in flight, overlapping the parsing of the
next (a write can block for long when the disk falls behind, and then the upload waits); making a
file durable (fsync, rename to its sha256) runs in a thread as soon as its part ends, while the next
part is still being received. A malformed body, an unexpected field or too many files is a
`RecordFormatError` (422); a file over the limit is `UploadTooLarge` (413); whatever was half-written by
a failed request is removed.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Collection
from dataclasses import dataclass
from typing import Any

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header

from diagnostics.errors import RecordFormatError
from service.blobs import Blobs, BlobWriter

__all__ = ["StoredFile", "receive_multipart"]

MAX_TEXT_BYTES = 4096
FLUSH_BYTES = 1 << 20
"""A file part's bytes are handed to its writer's thread in pieces of about this size."""


@dataclass(frozen=True)
class StoredFile:
    """A file part of the request, now in the blob store."""

    field: str
    filename: str
    sha256: str
    size: int


class _Parts:
    """The parser's callbacks: route each part's bytes to a blob writer (file fields) or a small buffer."""

    def __init__(self, blobs: Blobs, file_fields: Collection[str], text_fields: Collection[str],
                 max_files: int, max_file_bytes: int) -> None:
        self.blobs, self.file_fields, self.text_fields = blobs, file_fields, text_fields
        self.max_files, self.max_file_bytes = max_files, max_file_bytes
        self.files: list[tuple[str, str, BlobWriter]] = []
        self.texts: dict[str, str] = {}
        self.ended = False
        self._header_name = b""
        self._header_value = b""
        self._disposition = b""
        self._name = ""
        self._filename = ""
        self._writer: BlobWriter | None = None
        self._buffer = bytearray()
        self._text: bytearray | None = None
        self._ready: list[tuple[BlobWriter, bytearray, bool]] = []

    def callbacks(self) -> dict[str, object]:
        return {"on_part_begin": self.on_part_begin, "on_header_field": self.on_header_field,
                "on_header_value": self.on_header_value, "on_header_end": self.on_header_end,
                "on_headers_finished": self.on_headers_finished, "on_part_data": self.on_part_data,
                "on_part_end": self.on_part_end, "on_end": self.on_end}

    def on_part_begin(self) -> None:
        self._disposition = b""
        self._writer, self._text = None, None

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_name += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def on_header_end(self) -> None:
        if self._header_name.lower() == b"content-disposition":
            self._disposition = self._header_value
        self._header_name, self._header_value = b"", b""

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self._disposition)
        if b"name" not in options:
            raise RecordFormatError("a multipart part has no Content-Disposition name")
        self._name = options[b"name"].decode("utf-8", "replace")
        self._filename = options.get(b"filename", b"file").decode("utf-8", "replace")[:255] or "file"
        if self._name in self.file_fields:
            if len(self.files) >= self.max_files:
                raise RecordFormatError(f"more than {self.max_files} files in one request")
            self._writer = self.blobs.writer(limit=self.max_file_bytes)
            self.files.append((self._name, self._filename, self._writer))
        elif self._name in self.text_fields:
            if self._name in self.texts:
                raise RecordFormatError(f"multipart field {self._name!r} is given twice")
            self._text = bytearray()
        else:
            expected = sorted({*self.file_fields, *self.text_fields})
            raise RecordFormatError(f"unexpected multipart field {self._name!r}: this request takes {expected}")

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._writer is not None:
            self._buffer += memoryview(data)[start:end]
        elif self._text is not None:
            self._text += data[start:end]
            if len(self._text) > MAX_TEXT_BYTES:
                raise RecordFormatError(f"multipart field {self._name!r} is longer than {MAX_TEXT_BYTES} bytes")

    def on_part_end(self) -> None:
        if self._writer is not None:
            self._ready.append((self._writer, self._buffer, True))
            self._buffer = bytearray()
        elif self._text is not None:
            try:
                self.texts[self._name] = self._text.decode("utf-8")
            except UnicodeDecodeError:
                raise RecordFormatError(f"multipart field {self._name!r} is not UTF-8 text") from None
        self._writer, self._text = None, None

    def on_end(self) -> None:
        self.ended = True

    def drain(self, threshold: int) -> list[tuple[BlobWriter, bytearray, bool]]:
        """Bytes to hand to writers, in order: (writer, data, whether its part is complete). The part still
        being received is included once ``threshold`` bytes of it are buffered."""
        ready, self._ready = self._ready, []
        if self._writer is not None and len(self._buffer) >= max(threshold, 1):
            ready.append((self._writer, self._buffer, False))
            self._buffer = bytearray()
        return ready


async def receive_multipart(content_type: str | None, body: AsyncIterator[bytes], blobs: Blobs, *,
                            file_fields: Collection[str], text_fields: Collection[str] = (), max_files: int,
                            max_file_bytes: int) -> tuple[list[StoredFile], dict[str, str]]:
    """Store every file part of a multipart/form-data ``body`` in ``blobs``; return the files, in order,
    and the text fields."""
    kind, params = parse_options_header(content_type)
    if kind != b"multipart/form-data" or not params.get(b"boundary"):
        raise RecordFormatError("send the files as multipart/form-data (with a boundary)")
    parts = _Parts(blobs, file_fields, text_fields, max_files, max_file_bytes)
    parser = MultipartParser(params[b"boundary"], parts.callbacks())  # type: ignore[arg-type]
    loop = asyncio.get_running_loop()
    commits: list[asyncio.Future[tuple[str, int]]] = []
    writing: dict[int, asyncio.Future[None]] = {}  # per writer, the piece being written (one at a time)

    async def hand_over(threshold: int) -> None:
        for writer, data, complete in parts.drain(threshold):
            previous = writing.pop(id(writer), None)
            if previous is not None:
                await previous  # backpressure: a writer holds at most one piece in flight
            if data:
                writing[id(writer)] = loop.run_in_executor(None, writer.write, data)
            if complete:  # durable in a thread while the next part arrives
                last = writing.pop(id(writer), None)
                if last is not None:
                    await last
                commits.append(loop.run_in_executor(None, writer.commit))

    try:
        async for chunk in body:
            parser.write(chunk)
            await hand_over(FLUSH_BYTES)
        parser.finalize()
        await hand_over(FLUSH_BYTES)
        if not parts.ended:
            raise RecordFormatError("the multipart body ends before its closing boundary")
        stored = await asyncio.gather(*commits)
    except FormParserError as exc:
        await _discard(parts, [*writing.values(), *commits])
        raise RecordFormatError(f"malformed multipart body: {exc}") from None
    except BaseException:
        await _discard(parts, [*writing.values(), *commits])
        raise
    files = [StoredFile(field=name, filename=filename, sha256=sha, size=size)
             for (name, filename, _), (sha, size) in zip(parts.files, stored, strict=True)]
    return files, parts.texts


async def _discard(parts: _Parts, commits: list[asyncio.Future[Any]]) -> None:
    """Remove what a failed request half-wrote; complete files already committed stay (content-addressed,
    they may be another batch's too). Files still open are removed even if this wait is cancelled."""
    try:
        await asyncio.gather(*commits, return_exceptions=True)
    finally:
        for _, _, writer in parts.files:
            writer.abort()
