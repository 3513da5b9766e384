"""Image header sniffing: a PNG's or JPEG's size without decoding it, truncated JPEGs, and
decoding that fails on a JPEG libjpeg only warns about."""

from __future__ import annotations

import os
import struct
import tempfile
import threading
from pathlib import Path

import cv2
import numpy as np

from swifttrack.data.bop._json import BopFormatError

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOI = b"\xff\xd8"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the
# image size. 0xC4 (DHT), 0xC8 (JPG) and 0xCC (DAC) share the range but are not frames.
_SOF_MARKERS = frozenset(
    (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF)
)


def _encoded_image_complete(data: bytes) -> bool:
    """False for a JPEG cut short: no end-of-image marker after its last scan.

    OpenCV decodes a truncated JPEG with a warning and grey fill instead of failing
    (a truncated PNG fails to decode). Entropy-coded data byte-stuffs 0xFF, so an
    ``FF D9`` after the last ``FF DA`` (start of scan) is the real end of the image.
    """
    if data[:2] != _JPEG_SOI:
        return True
    return data.rfind(b"\xff\xd9") > data.rfind(b"\xff\xda") >= 0


def _image_size_from_header(path: Path) -> tuple[int, int] | None:
    """(width, height) px read from a PNG or JPEG header, or None if not recognised."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head[:8] == _PNG_SIGNATURE and len(head) >= 24:
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head[:2] != _JPEG_SOI:
                return None
            f.seek(2)
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    return None
                m = marker[1]
                if m in (0xD8, 0x01) or 0xD0 <= m <= 0xD7:
                    continue
                seg_len = struct.unpack(">H", f.read(2))[0]
                if m in _SOF_MARKERS:
                    data = f.read(5)
                    h, w = struct.unpack(">HH", data[1:5])
                    return int(w), int(h)
                f.seek(seg_len - 2, 1)
    except (OSError, struct.error):
        return None


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) px of an image: from its header, else by decoding it.

    Raises:
        BopFormatError: If the image cannot be decoded.
    """
    size = _image_size_from_header(path)
    if size is not None:
        return size
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise BopFormatError(f"{path}: unreadable image; expected a PNG/JPEG.")
    return (img.shape[1], img.shape[0])


_STDERR_LOCK = threading.Lock()


def decode_strict(data: bytes) -> tuple[np.ndarray | None, str]:
    """Decode an encoded image to (H, W, 3) uint8 BGR (None if undecodable), and what
    libjpeg warned while decoding it ("" for none).

    libjpeg reports corrupt entropy-coded data ("Corrupt JPEG data: premature end of data
    segment", bytes overwritten mid-file) as a warning on the process's stderr and OpenCV
    returns the image, partly garbage. For a JPEG, stderr (fd 2) is sent to a temporary
    file for the decode, under a lock, so the warning becomes the caller's to act on.
    """
    buf = np.frombuffer(data, np.uint8)
    if data[:2] != _JPEG_SOI:
        return cv2.imdecode(buf, cv2.IMREAD_COLOR), ""
    with _STDERR_LOCK, tempfile.TemporaryFile() as sink:
        try:
            saved = os.dup(2)
        except OSError:  # no stderr to catch
            return cv2.imdecode(buf, cv2.IMREAD_COLOR), ""
        try:
            os.dup2(sink.fileno(), 2)
            bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        said = sink.read(4096).decode(errors="replace").strip()
    return bgr, said
