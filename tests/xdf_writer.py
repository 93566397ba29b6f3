"""A minimal XDF 1.0 writer and a tiny LabRecorder for the tests.

XDF as specified at https://github.com/sccn/xdf/wiki/Specifications: the magic ``XDF:``,
then chunks of ``[NumLengthBytes][Length][Tag][Content]`` (``Length`` counts the tag and
the content; lengths and counts are variable-length integers: one byte 1, 4 or 8, then
that many little-endian bytes). :class:`XdfRecorder` pulls every sample of some pylsl
inlets with the outlets' own timestamps (no post-processing, as LabRecorder records) and
writes each pull as a Samples chunk, a clock offset (``inlet.time_correction()``) every few
seconds, and a footer per stream: what pyxdf (the reader researchers use) expects from a
LabRecorder file.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

FILE_HEADER, STREAM_HEADER, SAMPLES, CLOCK_OFFSET, BOUNDARY, STREAM_FOOTER = 1, 2, 3, 4, 5, 6
#: The Boundary chunk's content, fixed by the specification.
BOUNDARY_UUID = bytes([0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F,
                       0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4])
_NUMERIC = {"double64": "d", "float32": "f", "int64": "q", "int32": "i", "int16": "h",
            "int8": "b"}


def varlen(n: int) -> bytes:
    """A variable-length integer: the count of bytes that follow (1, 4 or 8), then them."""
    if n < 1 << 8:
        return b"\x01" + struct.pack("<B", n)
    if n < 1 << 32:
        return b"\x04" + struct.pack("<I", n)
    return b"\x08" + struct.pack("<Q", n)


class XdfWriter:
    """Chunks into one XDF file, in the order they are written."""

    def __init__(self, path: str | Path):
        self._f = open(path, "wb")  # noqa: SIM115 - closed by close()
        self._f.write(b"XDF:")
        self._formats: dict[int, str] = {}
        self.chunk(FILE_HEADER, b"<?xml version=\"1.0\"?><info><version>1.0</version>"
                                b"<datetime>" + time.strftime("%Y-%m-%dT%H:%M:%S%z").encode()
                   + b"</datetime></info>")

    def chunk(self, tag: int, content: bytes) -> None:
        body = struct.pack("<H", tag) + content
        self._f.write(varlen(len(body)) + body)

    def stream_header(self, stream_id: int, info_xml: str, channel_format: str) -> None:
        """``info_xml``: the stream's ``<info>`` document (pylsl ``StreamInfo.as_xml()``)."""
        self._formats[stream_id] = channel_format
        self.chunk(STREAM_HEADER, struct.pack("<I", stream_id) + info_xml.encode("utf-8"))

    def samples(self, stream_id: int, stamps, values) -> None:
        """One Samples chunk: every sample with its 8-byte timestamp."""
        if not len(stamps):
            return
        fmt = self._formats[stream_id]
        out = [struct.pack("<I", stream_id), varlen(len(stamps))]
        for stamp, sample in zip(stamps, values):
            out.append(b"\x08" + struct.pack("<d", stamp))
            if fmt == "string":
                for v in sample:
                    raw = v.encode("utf-8")
                    out.append(varlen(len(raw)) + raw)
            else:
                out.append(struct.pack(f"<{len(sample)}{_NUMERIC[fmt]}", *sample))
        self.chunk(SAMPLES, b"".join(out))

    def clock_offset(self, stream_id: int, collection_time_s: float, offset_s: float) -> None:
        """``collection_time_s`` on the stream's clock; ``offset_s`` added maps it to ours."""
        self.chunk(CLOCK_OFFSET, struct.pack("<Idd", stream_id, collection_time_s, offset_s))

    def boundary(self) -> None:
        self.chunk(BOUNDARY, BOUNDARY_UUID)

    def stream_footer(self, stream_id: int, first_s: float, last_s: float, count: int,
                      offsets: list[tuple[float, float]]) -> None:
        xml = ("<?xml version=\"1.0\"?><info>"
               f"<first_timestamp>{first_s!r}</first_timestamp>"
               f"<last_timestamp>{last_s!r}</last_timestamp>"
               f"<sample_count>{count}</sample_count><clock_offsets>"
               + "".join(f"<offset><time>{t!r}</time><value>{v!r}</value></offset>"
                         for t, v in offsets)
               + "</clock_offsets></info>")
        self.chunk(STREAM_FOOTER, struct.pack("<I", stream_id) + xml.encode("utf-8"))

    def close(self) -> None:
        self._f.close()


class XdfRecorder:
    """Records pylsl inlets into an XDF file on a thread, as LabRecorder does: the samples
    with the outlets' timestamps, and the inlets' clock offsets every ``offset_every_s``.

    ``counts`` and ``strings`` (the first channel of string streams) say what was recorded
    so far; :meth:`stop` pulls what is left, writes the footers and closes the file.
    """

    def __init__(self, path: str | Path, inlets, offset_every_s: float = 2.0):
        self.inlets = list(inlets)
        self.offset_every_s = offset_every_s
        self.counts = [0] * len(self.inlets)
        self.strings: list[list[str]] = [[] for _ in self.inlets]  # first channel, strings
        self._first = [None] * len(self.inlets)
        self._last = [None] * len(self.inlets)
        self.lost: set[int] = set()  # inlets whose stream ended
        self._offsets: list[list[tuple[float, float]]] = [[] for _ in self.inlets]
        self._xdf = XdfWriter(path)
        for k, inlet in enumerate(self.inlets):
            info = inlet.info(timeout=10.0)  # the full header, desc() included
            self._xdf.stream_header(k + 1, info.as_xml(), _format_name(info))
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="xdf-recorder", daemon=True)
        self._thread.start()

    def _measure_offsets(self, final: bool = False) -> None:
        from pylsl import local_clock
        from pylsl.util import LostError

        for k, inlet in enumerate(self.inlets):
            if k in self.lost:
                continue
            try:
                offset = inlet.time_correction(timeout=2.0 if final else 10.0)
            except (LostError, TimeoutError):
                if not final:
                    raise
                continue  # a stream that ended keeps the offsets measured while it ran
            now = local_clock()
            # LabRecorder's convention: the collection time on the stream's clock
            self._offsets[k].append((now - offset, offset))
            self._xdf.clock_offset(k + 1, now - offset, offset)

    def _pull(self) -> int:
        from pylsl.util import LostError

        n = 0
        for k, inlet in enumerate(self.inlets):
            if k in self.lost:
                continue
            try:
                values, stamps = inlet.pull_chunk(timeout=0.0, max_samples=8192)
            except LostError:  # its outlet closed (the test checks that nothing is missing)
                self.lost.add(k)
                continue
            if stamps:
                self._xdf.samples(k + 1, stamps, values)
                self.counts[k] += len(stamps)
                if values and isinstance(values[0][0], str):
                    self.strings[k].extend(v[0] for v in values)
                self._first[k] = stamps[0] if self._first[k] is None else self._first[k]
                self._last[k] = stamps[-1]
                n += len(stamps)
        return n

    def _run(self) -> None:
        try:
            self._measure_offsets()
            next_offsets = time.monotonic() + self.offset_every_s
            while not self._stop.is_set():
                if not self._pull():
                    self._stop.wait(0.02)
                if time.monotonic() >= next_offsets:
                    self._measure_offsets()
                    self._xdf.boundary()
                    next_offsets = time.monotonic() + self.offset_every_s
        except BaseException as err:  # noqa: BLE001 - reported by stop()
            self._error = err

    def check(self) -> None:
        """Raise what stopped the recording thread, if anything did."""
        if self._error is not None:
            raise self._error

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(30.0)
        try:
            self.check()
            while self._pull():
                pass
            self._measure_offsets(final=True)
            for k in range(len(self.inlets)):
                self._xdf.stream_footer(k + 1, self._first[k] or 0.0, self._last[k] or 0.0,
                                        self.counts[k], self._offsets[k])
        finally:
            self._xdf.close()


def _format_name(info) -> str:
    import pylsl

    names = {pylsl.cf_double64: "double64", pylsl.cf_float32: "float32",
             pylsl.cf_int64: "int64", pylsl.cf_int32: "int32", pylsl.cf_int16: "int16",
             pylsl.cf_int8: "int8", pylsl.cf_string: "string"}
    return names[info.channel_format()]
