"""The rig's own recording of a realtime run: the plant emulator captures the bus, the bench collects.

A HIL target records on its real-time side and leaves the host to configure and collect. In a
realtime ``bench run`` the plant emulator hears every frame on the bus anyway (it drains its socket
every tick), so it keeps them, with their receive instants, in a capture file the bench reads after
the run; the bench itself stays asleep while the loop runs (measured: a bench that woke to receive and
record ~12,800 frames/s cost the two loop processes 20-30 % of their CPU time on a 2-vCPU host).

File layout (little endian), written through a shared memory map so that what the plant wrote is in
the file even if the plant is killed (at most the frames of the tick in progress are not committed);
the file lives in RAM (``/dev/shm``, see :func:`rig_capture_path`):

- header (:data:`HEADER`): magic, a sequence number (odd while the plant rewrites the header: the
  reader retries, see :func:`read_status`), the committed end offset, the open block's offset, the plant's last
  loop instant and the last driver heartbeat it heard (``time.monotonic_ns()``), the offset from the
  monotonic to the wall clock, that heartbeat's payload, the emulated tick count and flags
  (:data:`FLAG_STARTED`: setpoint 0 seen; :data:`FLAG_DONE`: the profile ran to its end), and the
  loop instant of the tick that ended the profile (the end of the judged window);
- blocks, each :data:`BLOCK` (frame count, payload bytes, first and last log time) followed by a
  ``/can/capture`` payload (:func:`bench.recording.writer.pack_capture` format): every frame the
  plant heard or sent, in the order it handled them, wall-clock log times.

Control-plane frames (everything but the loop's messages) also go, one record each, to a second
file (``<path>.control``, plain appends): the bench decodes those into ``/can/raw``, the decoded topics
and the node-state events; the blocks are copied into ``/can/capture`` without being unpacked, so a
recording of any length is finished in about the time it takes to copy the file.
"""

from __future__ import annotations

import hashlib
import mmap
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from bench.errors import RecordingError
from bench.recording.writer import CAPTURE_HEAD, pack_capture, unpack_capture

MAGIC = b"SEARIG2\0"
#: magic, sequence number, end, block offset, last loop ns, driver heartbeat ns, wall - monotonic ns,
#: heartbeat, tick, flags, the loop instant of the tick that ended the profile (0 until then)
HEADER = struct.Struct("<8sQQQqqq8sIIq")
_SEQ = struct.Struct("<Q")
_SEQ_AT = 8
_BODY = struct.Struct("<" + HEADER.format[4:])  # the header after magic and sequence number
_BODY_AT = _SEQ_AT + _SEQ.size
#: how long read_status retries a torn header (the plant rewrites it in ~1 us, unless descheduled)
READ_RETRY_S = 0.002
BLOCK = struct.Struct("<IIqq")  # frames, payload bytes, first log time, last log time
_FRAME = CAPTURE_HEAD  # a frame as in a /can/capture payload
FLAG_STARTED = 1
FLAG_DONE = 2
#: frames per block (the size of one /can/capture message)
BLOCK_FRAMES = 512
_GROW = 4 << 20


#: a RAM-backed directory for the captures (Linux): no writeback, so the plant's writes never wait on
#: the disk (measured with the capture on ext4: plant stalls of 20-30 ms, the driver's watchdog tripped)
SHM_DIR = Path("/dev/shm")


def rig_capture_path(recording: Path) -> Path:
    """Where the rig's capture of the run recorded to ``recording`` is kept until the bench has copied
    it in (``bench recover`` takes it from there when the bench was killed): in :data:`SHM_DIR` under
    a name made from the recording's absolute path, or beside the recording where there is none."""
    if SHM_DIR.is_dir() and os.access(SHM_DIR, os.W_OK):
        key = hashlib.sha1(str(Path(recording).resolve()).encode()).hexdigest()[:20]
        return SHM_DIR / f"sea-bench-{key}.rig"
    return recording.with_name(recording.name + ".rig")


def control_path(path: Path) -> Path:
    """Where the control-plane frames of capture ``path`` are appended."""
    return path.with_name(path.name + ".control")


class RigCaptureWriter:
    """The plant's side: :meth:`add` every frame, :meth:`commit` once per tick (cheap: no syscalls
    except when the file grows)."""

    def __init__(self, path: Path, *, loop_ids: frozenset[int] | set[int], size_hint: int = 8 << 20) -> None:
        self.path = Path(path)
        self._loop_ids = loop_ids
        self._wall_offset_ns = _wall_minus_mono_ns()
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self._size = max(size_hint, 1 << 16)
        os.ftruncate(self._fd, self._size)
        self._mm = mmap.mmap(self._fd, self._size)
        self._ctl = os.open(control_path(self.path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self._end = HEADER.size
        self._block = -1  # offset of the open block (none yet)
        self._nframes = 0
        self._first = self._last = 0
        self.loop_ns = 0
        self.driver_hb_ns = 0
        self.driver_hb = b"\0" * 8
        self.tick = 0
        self.flags = 0
        self.done_ns = 0
        self._seq = 0
        self.commit()
        self._mm[:len(MAGIC)] = MAGIC  # last: a reader sees no header until its fields are written

    def add(self, mono_s: float, arbitration_id: int, data: bytes) -> None:
        """One frame heard or sent at ``mono_s`` (``time.monotonic()`` seconds)."""
        t = int(mono_s * 1e9) + self._wall_offset_ns
        n = len(data)
        if self._block < 0 or self._nframes >= BLOCK_FRAMES:
            self._open_block(t)
        need = self._end + _FRAME.size + n
        if need > self._size:
            self._grow(need)
        _FRAME.pack_into(self._mm, self._end, t, arbitration_id, n)
        self._mm[self._end + _FRAME.size:need] = data
        self._end = need
        self._nframes += 1
        self._last = t
        if arbitration_id not in self._loop_ids:
            os.write(self._ctl, _FRAME.pack(t, arbitration_id, n) + bytes(data))

    def _open_block(self, t: int) -> None:
        self._close_block()
        need = self._end + BLOCK.size
        if need > self._size:
            self._grow(need)
        self._block = self._end
        self._end = need
        self._nframes, self._first, self._last = 0, t, t

    def _close_block(self) -> None:
        if self._block >= 0:
            # bytes packed first, then copied in: a block header is never zeroed in place (a plant killed
            # here leaves the old or the new one)
            self._mm[self._block:self._block + BLOCK.size] = BLOCK.pack(
                self._nframes, self._end - self._block - BLOCK.size, self._first, self._last)

    def _grow(self, need: int) -> None:
        self._size = max(need, self._size * 2, self._size + _GROW)
        os.ftruncate(self._fd, self._size)
        self._mm.resize(self._size)

    def commit(self) -> None:
        """Make everything added so far, and the status fields, visible in the file.

        The header is rewritten under a sequence lock: the number is odd while the fields change, and
        every write is a copy of bytes packed beforehand (``struct.pack_into`` zeroes its target before
        it fills it in, so a reader of the shared map could see a zero magic or half-written fields).
        The lock relies on stores becoming visible in program order (x86-64)."""
        self._close_block()
        mm, seq = self._mm, self._seq
        body = _BODY.pack(self._end, max(self._block, 0), self.loop_ns, self.driver_hb_ns, self._wall_offset_ns,
                          self.driver_hb, self.tick, self.flags, self.done_ns)
        mm[_SEQ_AT:_BODY_AT] = _SEQ.pack(seq + 1)
        mm[_BODY_AT:HEADER.size] = body
        mm[_SEQ_AT:_BODY_AT] = _SEQ.pack(seq + 2)
        self._seq = seq + 2

    def close(self) -> None:
        """Commit, shrink the file to what was written and close it."""
        self.commit()
        self._mm.flush()
        self._mm.close()
        os.ftruncate(self._fd, self._end)
        os.close(self._fd)
        os.close(self._ctl)


@dataclass(frozen=True)
class RigStatus:
    """The plant's status fields, as read from the capture's header."""

    end: int
    loop_mono_s: float
    driver_hb_mono_s: float
    wall_offset_ns: int
    driver_heartbeat: bytes
    tick: int
    started: bool
    done: bool
    done_mono_s: float
    open_block: int = 0  # offset of the block the plant is filling: the blocks before it are final


def read_status(path: Path, last: RigStatus | None = None) -> RigStatus | None:
    """The header of capture ``path``: None while the plant has not created it, ``last`` (the caller's
    previous status) while the plant is rewriting it. A torn read (the sequence number odd, or changed
    while the header was read) is retried for up to :data:`READ_RETRY_S`; a plant descheduled in the
    middle of its write leaves nothing new to know until it runs again (the caller's freeze watch sees
    its loop instant stand still)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        give_up = None
        while True:
            raw = os.pread(fd, HEADER.size, 0)
            if len(raw) < HEADER.size:
                return None
            magic, seq, end, _blk, loop_ns, hb_ns, offset, hb, tick, flags, done_ns = HEADER.unpack(raw)
            if magic != MAGIC:
                if magic == b"\0" * 8:  # created, its header not written yet
                    return None
                raise RecordingError(f"{path}: not a rig capture (magic {magic!r})")
            if seq % 2 == 0 and os.pread(fd, _SEQ.size, _SEQ_AT) == raw[_SEQ_AT:_BODY_AT]:
                return RigStatus(end, loop_ns * 1e-9, hb_ns * 1e-9, offset, hb, tick, bool(flags & FLAG_STARTED),
                                 bool(flags & FLAG_DONE), done_ns * 1e-9, _blk)
            now = time.monotonic()
            if give_up is None:
                give_up = now + READ_RETRY_S
            elif now > give_up:
                return last
            os.sched_yield()  # the plant may be waiting for this CPU to finish its write
    finally:
        os.close(fd)


def iter_blocks(path: Path, *, after_ns: int | None = None) -> Iterator[tuple[int, int, int, bytes]]:
    """``(frames, first_ns, last_ns, payload)`` of every committed block of capture ``path``, in order,
    read block by block (``pread``: memory does not grow with its length; a map of the file would put
    every page it touched in the bench's resident set: +48 MB for a 167 s run). ``after_ns``: frames logged
    before it are left out (a block is unpacked only when it straddles the limit). Raises
    :class:`RecordingError` naming the file at a block that is not valid (what came before was given)."""
    with open(path, "rb") as fh:
        fd = fh.fileno()
        size = os.fstat(fd).st_size
        if size < HEADER.size:
            raise RecordingError(f"{path}: not a rig capture ({size} bytes)")
        head = os.pread(fd, HEADER.size, 0)
        if head[:8] != MAGIC:
            raise RecordingError(f"{path}: not a rig capture")
        end = min(HEADER.unpack_from(head, 0)[2], size)
        i = HEADER.size
        while i + BLOCK.size <= end:
            n, nbytes, first, last = BLOCK.unpack(os.pread(fd, BLOCK.size, i))
            if not (0 <= n <= BLOCK_FRAMES and 0 <= nbytes <= end - i - BLOCK.size and 0 <= first <= last):
                raise RecordingError(f"{path}: block at offset {i} is not valid (frames {n}, bytes {nbytes}, "
                                     f"log times {first}..{last})")
            i += BLOCK.size
            payload = os.pread(fd, nbytes, i)
            i += nbytes
            if n == 0 or not payload or (after_ns is not None and last < after_ns):
                continue
            if after_ns is not None and first < after_ns:
                kept = [f for f in unpack_capture(payload) if f.log_time_ns >= after_ns]
                payload, n, first = pack_capture(kept), len(kept), kept[0].log_time_ns
            yield n, first, last, payload


def closed_blocks(path: Path, start: int, stop: int) -> tuple[list[bytes], int]:
    """The payloads of the blocks from file offset ``start`` (:data:`HEADER`.size for the first) up to
    ``stop`` (a status's ``open_block``: the blocks before it are final while the plant writes), and the
    offset to read from next. For a view of the run while it goes; :func:`iter_blocks` reads it after."""
    out: list[bytes] = []
    if stop <= start:
        return out, start
    with open(path, "rb") as fh:
        raw = os.pread(fh.fileno(), stop - start, start)
    i = 0
    while i + BLOCK.size <= len(raw):
        n, nbytes, _first, _last = BLOCK.unpack_from(raw, i)
        if not (0 <= n <= BLOCK_FRAMES and i + BLOCK.size + nbytes <= len(raw)):
            raise RecordingError(f"{path}: block at offset {start + i} is not valid (frames {n}, bytes {nbytes})")
        out.append(raw[i + BLOCK.size:i + BLOCK.size + nbytes])
        i += BLOCK.size + nbytes
    return out, start + i


def latest_by_id(payload: bytes, into: dict[int, bytes] | None = None) -> dict[int, bytes]:
    """The last data of each arbitration id in a /can/capture payload (record heads walked, frames not
    unpacked): what a live view of the bus needs of a block."""
    out = {} if into is None else into
    i, n, size, head = 0, len(payload), _FRAME.size, _FRAME.unpack_from
    while i + size <= n:
        _t, fid, dlc = head(payload, i)
        i += size
        if i + dlc > n:
            break
        out[fid] = payload[i:i + dlc]
        i += dlc
    return out


def iter_control(path: Path) -> Iterator[tuple[int, int, bytes]]:
    """``(log_time_ns, arbitration_id, data)`` of every control-plane frame of capture ``path``
    (records in the /can/capture payload format; a cut-off last record is dropped)."""
    try:
        data = control_path(path).read_bytes()
    except FileNotFoundError:
        return
    for f in unpack_capture(data):
        yield f.log_time_ns, f.arbitration_id, f.data


def _wall_minus_mono_ns() -> int:
    """Wall clock minus monotonic clock (ns): log times are wall-clock, receive stamps monotonic."""
    return time.time_ns() - time.monotonic_ns()
