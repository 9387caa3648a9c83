"""ROS image messages to the grey uint8 frames the detector reads.

``sensor_msgs/Image`` (raw pixels) and ``sensor_msgs/CompressedImage`` (JPEG or PNG bytes) become a
(H, W) uint8 array exactly as OpenCV would make it:

- ``mono8`` / ``8UC1``: the pixels.
- ``mono16`` / ``16UC1``: the high byte, ``v >> 8`` (what ``cv2.imread(..., IMREAD_GRAYSCALE)``
  gives for a 16-bit PNG); ``is_bigendian`` is honoured.
- ``bgr8``, ``rgb8``, ``bgra8``, ``rgba8`` (and their 16-bit forms, high byte first):
  ``cv2.cvtColor(..., COLOR_*2GRAY)``, i.e. ``0.299 R + 0.587 G + 0.114 B`` rounded.
- ``bayer_rggb8``, ``bayer_bggr8``, ``bayer_gbrg8``, ``bayer_grbg8`` (and ``*16``): OpenCV's
  demosaicing to grey, with cv_bridge's pattern names (ROS ``rggb`` is OpenCV ``BayerBG``: OpenCV
  names the pattern by the second row's first two pixels).
- Compressed: ``cv2.imdecode(data, IMREAD_GRAYSCALE)``, the same call (and the same pixels) as
  ``cv2.imread`` of a drive folder's file holding the same bytes. The ``format`` field is only
  reported; the bytes' magic number decides (JPEG ``FF D8 FF``, PNG ``89 50 4E 47``).

Rows may be padded (``step`` >= width x bytes per pixel). Anything else (``32FC1`` depth,
``yuv422``, ``compressedDepth``) is a ``ValueError`` whose text the recording reader puts in its
one-line error.

Example:
    >>> import numpy as np
    >>> data = np.array([[10, 20, 30], [40, 50, 60]], np.uint8).reshape(-1)   # one bgr8 row of 2
    >>> raw_to_grey("bgr8", 1, 2, 6, False, data).tolist()
    [[22, 52]]
    >>> raw_to_grey("mono16", 1, 2, 4, False, np.array([0, 1, 255, 2], np.uint8)).tolist()
    [[1, 2]]
"""

from __future__ import annotations

import numpy as np

JPEG_MAGIC = b"\xff\xd8\xff"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# encoding -> (channels, bytes per channel, cv2 conversion name or None for grey)
_COLOUR = {
    "mono8": (1, 1, None), "8UC1": (1, 1, None), "mono16": (1, 2, None), "16UC1": (1, 2, None),
    "bgr8": (3, 1, "COLOR_BGR2GRAY"), "rgb8": (3, 1, "COLOR_RGB2GRAY"),
    "bgra8": (4, 1, "COLOR_BGRA2GRAY"), "rgba8": (4, 1, "COLOR_RGBA2GRAY"),
    "bgr16": (3, 2, "COLOR_BGR2GRAY"), "rgb16": (3, 2, "COLOR_RGB2GRAY"),
    "bgra16": (4, 2, "COLOR_BGRA2GRAY"), "rgba16": (4, 2, "COLOR_RGBA2GRAY"),
}
# ROS bayer pattern -> OpenCV's name for it (cv_bridge's table)
_BAYER = {"rggb": "COLOR_BayerBG2GRAY", "bggr": "COLOR_BayerRG2GRAY",
          "gbrg": "COLOR_BayerGR2GRAY", "grbg": "COLOR_BayerGB2GRAY"}
RAW_ENCODINGS = tuple(_COLOUR) + tuple(f"bayer_{p}{b}" for p in _BAYER for b in (8, 16))


def raw_layout(encoding: str) -> tuple[int, int, str | None]:
    """(channels, bytes per channel, cv2 conversion) of a raw encoding; ValueError if unknown."""
    if encoding in _COLOUR:
        return _COLOUR[encoding]
    if encoding.startswith("bayer_") and encoding[6:10] in _BAYER and encoding[10:] in ("8", "16"):
        return 1, 1 if encoding[10:] == "8" else 2, _BAYER[encoding[6:10]]
    raise ValueError(f"an image encoding ceilnav converts to grey ({', '.join(RAW_ENCODINGS)})")


def check_raw(encoding: str, height: int, width: int, step: int, nbytes: int) -> None:
    """ValueError unless a raw image of this encoding and size fits in ``nbytes`` bytes."""
    ch, depth, _ = raw_layout(encoding)
    if height < 1 or width < 1:
        raise ValueError(f"an image of at least 1 x 1 pixels, got {width} x {height}")
    if step < width * ch * depth or nbytes < step * height:
        raise ValueError(f"{step * height} bytes for {width} x {height} {encoding} "
                         f"(step {step}, at least {width * ch * depth}), got {nbytes}")


def raw_to_grey(encoding: str, height: int, width: int, step: int, is_bigendian: bool,
                data) -> np.ndarray:
    """(H, W) uint8 grey image of a ``sensor_msgs/Image``'s fields (see the module docstring)."""
    import cv2

    ch, depth, code = raw_layout(encoding)
    buf = np.frombuffer(memoryview(data), np.uint8)
    check_raw(encoding, height, width, step, buf.size)
    rows = buf[:step * height].reshape(height, step)[:, :width * ch * depth]  # (H, W*ch*depth)
    if depth == 2:
        px = rows.view(">u2" if is_bigendian else "<u2")  # (H, W*ch)
        rows = (px >> 8).astype(np.uint8)
    img = np.ascontiguousarray(rows.reshape(height, width, ch) if ch > 1 else rows)
    if code is None:
        return img
    return cv2.cvtColor(img, getattr(cv2, code))


def compressed_kind(data) -> str | None:
    """'jpeg' or 'png' from the bytes' magic number; None for anything else."""
    head = bytes(memoryview(data)[:8])
    if head.startswith(JPEG_MAGIC):
        return "jpeg"
    if head.startswith(PNG_MAGIC):
        return "png"
    return None


def compressed_to_grey(data) -> np.ndarray | None:
    """(H, W) uint8 grey image of JPEG or PNG bytes (``cv2.imdecode``); None if undecodable."""
    import cv2

    buf = np.frombuffer(memoryview(data), np.uint8)
    if buf.size == 0:
        return None
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def compressed_size(data) -> tuple[int, int] | None:
    """(width, height) from a JPEG or PNG header without decoding the pixels; None if the header
    is unreadable."""
    import io

    from PIL import Image

    try:
        with Image.open(io.BytesIO(bytes(memoryview(data)))) as im:
            return int(im.size[0]), int(im.size[1])
    except Exception:  # PIL raises several kinds for bytes that are no image
        return None
