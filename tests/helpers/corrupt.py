"""Damage a stored file the way a failing disk does: one bit flipped inside one member of a zip file (a ``torch.save``
checkpoint, an ``.npz``)."""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path


def member_offset(path: Path, suffix: str) -> int:
    """The file offset of the first byte of the zip member whose name ends with ``suffix``."""
    with zipfile.ZipFile(path) as archive:
        info = next(i for i in archive.infolist() if i.filename.endswith(suffix))
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        header = f.read(30)
    name_length, extra_length = struct.unpack("<HH", header[26:30])
    return info.header_offset + 30 + name_length + extra_length


def flip_bit(path: Path, suffix: str, byte: int = 0, bit: int = 6) -> None:
    """Flip bit ``bit`` of byte ``byte`` of the member ``*suffix`` of the zip file ``path`` (in place)."""
    offset = member_offset(path, suffix) + byte
    content = bytearray(path.read_bytes())
    content[offset] ^= 1 << bit
    path.write_bytes(bytes(content))
