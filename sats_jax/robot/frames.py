"""Camera frames on the wire: the FRAME reply's payload, encoded and decoded.

A FRAME reply carries one RGB image as base64 text on its single line, either
as a PNG (``fmt=png``, 8-bit RGB, zlib-compressed) or as raw row-major bytes
(``fmt=rgb``).  The PNG writer and reader here use only ``zlib``/``struct`` so
the link needs no imaging library; the reader accepts any 8-bit RGB PNG
(all five row filters), which is what the emulator and most cameras write.
"""

from __future__ import annotations

import base64
import struct
import zlib

import numpy as np

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
  return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(frame: np.ndarray, level: int = 1) -> bytes:
  """Encodes an RGB frame as a PNG file.

  Args:
    frame: [H, W, 3] uint8.
    level: zlib level (1 is fast and already small for rendered scenes).

  Returns:
    The PNG bytes.
  """
  frame = _check_frame(frame)
  height, width, _ = frame.shape
  rows = np.concatenate([np.zeros((height, 1), np.uint8), frame.reshape(height, width * 3)], axis=1)
  header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
  return (_PNG_MAGIC + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(rows.tobytes(), level))
          + _chunk(b"IEND", b""))


def decode_png(data: bytes) -> np.ndarray:
  """Decodes an 8-bit RGB, non-interlaced PNG into [H, W, 3] uint8.

  Raises:
    ValueError: for anything else, or a corrupt file.
  """
  if not data.startswith(_PNG_MAGIC):
    raise ValueError("not a PNG")
  pos, idat, header = len(_PNG_MAGIC), [], None
  while pos + 8 <= len(data):
    (length,), kind = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
    body, crc = data[pos + 8:pos + 8 + length], data[pos + 8 + length:pos + 12 + length]
    if len(body) != length or len(crc) != 4 or zlib.crc32(kind + body) != struct.unpack(">I", crc)[0]:
      raise ValueError(f"corrupt PNG chunk {kind!r}")
    if kind == b"IHDR":
      header = struct.unpack(">IIBBBBB", body)
    elif kind == b"IDAT":
      idat.append(body)
    elif kind == b"IEND":
      break
    pos += 12 + length
  if header is None:
    raise ValueError("PNG without IHDR")
  width, height, depth, color, _, _, interlace = header
  if (depth, color, interlace) != (8, 2, 0):
    raise ValueError(f"only 8-bit RGB non-interlaced PNG is supported, got depth={depth} color={color}")
  raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
  stride = width * 3
  if raw.size != height * (stride + 1):
    raise ValueError("PNG data does not match its size")
  rows = raw.reshape(height, stride + 1)
  out = np.zeros((height, stride), np.int32)
  prev = np.zeros(stride, np.int32)
  for i in range(height):
    kind, line = rows[i, 0], rows[i, 1:].astype(np.int32)
    if kind == 0:
      cur = line
    elif kind == 2:
      cur = (line + prev) & 255
    elif kind in (1, 3, 4):  # these depend on the pixel to the left: a scalar loop
      cur = np.zeros(stride, np.int32)
      for j in range(stride):
        left = cur[j - 3] if j >= 3 else 0
        up, up_left = prev[j], prev[j - 3] if j >= 3 else 0
        if kind == 1:
          pred = left
        elif kind == 3:
          pred = (left + up) >> 1
        else:
          p = left + up - up_left
          pa, pb, pc = abs(p - left), abs(p - up), abs(p - up_left)
          pred = left if pa <= pb and pa <= pc else up if pb <= pc else up_left
        cur[j] = (line[j] + pred) & 255
    else:
      raise ValueError(f"bad PNG filter {kind}")
    out[i], prev = cur, cur
  return out.astype(np.uint8).reshape(height, width, 3)


def encode_frame(frame: np.ndarray, fmt: str = "PNG") -> str:
  """The ``key=value`` fields of a FRAME reply for ``frame``.

  Args:
    frame: [H, W, 3] uint8.
    fmt: ``PNG`` or ``RGB``.

  Returns:
    ``"width=W height=H fmt=png data=<base64>"``.
  """
  frame = _check_frame(frame)
  payload = encode_png(frame) if fmt == "PNG" else frame.tobytes()
  height, width, _ = frame.shape
  return f"width={width} height={height} fmt={fmt.lower()} data={base64.b64encode(payload).decode('ascii')}"


def decode_frame(fields: dict[str, str]) -> np.ndarray:
  """Decodes the fields of a FRAME reply into [H, W, 3] uint8.

  Raises:
    ValueError: for missing fields, bad base64 or a payload of the wrong size.
  """
  try:
    width, height, fmt = int(fields["width"]), int(fields["height"]), fields["fmt"]
    payload = base64.b64decode(fields["data"], validate=True)
  except (KeyError, ValueError) as e:
    raise ValueError(f"malformed FRAME reply: {e}") from e
  if fmt == "png":
    frame = decode_png(payload)
  elif fmt == "rgb":
    if len(payload) != width * height * 3:
      raise ValueError("raw frame does not match its size")
    frame = np.frombuffer(payload, np.uint8).reshape(height, width, 3).copy()
  else:
    raise ValueError(f"unknown frame format {fmt!r}")
  if frame.shape != (height, width, 3):
    raise ValueError(f"frame is {frame.shape}, reply says {height}x{width}")
  return frame


def _check_frame(frame) -> np.ndarray:
  frame = np.asarray(frame)
  if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
    raise ValueError(f"a frame is uint8 [H, W, 3], got {frame.dtype} {frame.shape}")
  return np.ascontiguousarray(frame)
