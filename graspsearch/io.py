"""Range views from files, the way depth cameras and their tools write them.

A view on disk is two files:

- the depth image: a 16-bit greyscale PNG of depth in units of ``depth_scale`` metres (millimetres by
  default; 0 = no return), or a ``.npy`` array, float32 metres (0 or NaN = no return) or uint16 units;
- the camera file, JSON::

      {"width": 640, "height": 480, "fx": 570.3, "fy": 570.3, "cx": 319.5, "cy": 239.5,
       "depth_scale": 0.001,
       "world_M_sensor": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
       "sensor_id": "cam0", "noise": {"sigma0": 0.0005, "k": 0.0012}}

  ``depth_scale`` is metres per unit of the PNG (0.001: millimetres), ``world_M_sensor`` maps the
  camera frame (x right, y down, z along the optical axis) into the world (z up, metres), rows of a 4x4
  rigid transform; ``sensor_id`` and ``noise`` are optional. Pixel (u, v) looks along
  ``((u - cx) / fx, (v - cy) / fy, 1)``, with pixel centres at integer coordinates (the usual pinhole
  convention of calibration tools).

Every reader validates and raises ``ValueError`` whose message names the file and what is wrong with it:
a PNG of the wrong bit depth or colour type, a truncated or corrupt file, a camera file with a missing key,
a pose that is not rigid, an image whose size differs from the camera's. This module also holds the
small PNG writer the renderer uses (zlib, no imaging library).
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .rangeview import NoiseModel, RangeView, check_pose

__all__ = [
    "Camera",
    "CAMERA_KEYS",
    "camera_from_dict",
    "camera_to_dict",
    "camera_of_view",
    "read_camera",
    "write_camera",
    "read_depth",
    "write_depth",
    "read_view",
    "write_view",
    "record_view",
    "read_png",
    "write_png",
    "png_header",
]

#: The keys every camera file must have.
CAMERA_KEYS: tuple[str, ...] = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale", "world_M_sensor")
_OPTIONAL_KEYS: tuple[str, ...] = ("sensor_id", "noise", "seq", "stamp")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOUR_TYPES = {0: "greyscale", 2: "RGB", 3: "palette", 4: "greyscale+alpha", 6: "RGBA"}
_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


@dataclass(frozen=True, eq=False)
class Camera:
    """Intrinsics, depth encoding and pose of one depth camera, as its camera file holds them.

    Attributes
    ----------
    width, height : image size, pixels
    fx, fy, cx, cy : pinhole intrinsics, pixels (pixel centres at integer coordinates)
    depth_scale : metres per unit of a 16-bit depth PNG (0.001 = millimetres)
    world_M_sensor : (4, 4) float64, rigid, the camera frame in the world
    sensor_id : name of the sensor
    noise : depth noise model; ``None`` means the library's default
    seq : sequence number of the view (optional in the file, 0 when absent)
    stamp : acquisition time, seconds since the Unix epoch (optional, 0 when absent)
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001
    world_M_sensor: np.ndarray = field(default_factory=lambda: np.eye(4))
    sensor_id: str = "cam0"
    noise: NoiseModel | None = None
    seq: int = 0
    stamp: float = 0.0


def _number(d: dict, key: str, where: str, *, positive: bool = False) -> float:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{where}: {key} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise ValueError(f"{where}: {key} must be finite, got {v!r}")
    if positive and v <= 0:
        raise ValueError(f"{where}: {key} must be > 0, got {v!r}")
    return float(v)


def camera_from_dict(d: dict, where: str = "camera") -> Camera:
    """Validate a camera description (the camera file's JSON object) and build a :class:`Camera`.

    ``where`` prefixes every error message (the file name). Raises ``ValueError`` naming a missing key,
    a value of the wrong type or range, or a pose that is not rigid. Unknown keys are ignored.
    """
    if not isinstance(d, dict):
        raise ValueError(f"{where}: a camera file must hold a JSON object, got {type(d).__name__}")
    missing = [k for k in CAMERA_KEYS if k not in d]
    if missing:
        raise ValueError(
            f"{where}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(a camera file needs {', '.join(CAMERA_KEYS)})"
        )
    size = {}
    for key in ("width", "height"):
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int) and not (isinstance(v, float) and v.is_integer()):
            raise ValueError(f"{where}: {key} must be a whole number of pixels, got {v!r}")
        if v < 2:
            raise ValueError(f"{where}: {key} must be at least 2 pixels, got {v!r}")
        size[key] = int(v)
    fx = _number(d, "fx", where, positive=True)
    fy = _number(d, "fy", where, positive=True)
    cx = _number(d, "cx", where)
    cy = _number(d, "cy", where)
    scale = _number(d, "depth_scale", where, positive=True)
    if scale > 1.0:
        raise ValueError(
            f"{where}: depth_scale is metres per unit of the depth PNG (0.001 for millimetres), "
            f"got {scale!r}; "
            f"a value of units per metre must be written as its inverse ({1.0 / scale:g})"
        )
    raw = d["world_M_sensor"]
    try:
        pose = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: world_M_sensor must be a 4x4 array of numbers, got {raw!r}") from None
    if pose.shape == (16,):
        pose = pose.reshape(4, 4)
    try:
        pose = check_pose(pose, "world_M_sensor")
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    sensor_id = d.get("sensor_id", "cam0")
    if not isinstance(sensor_id, str) or not sensor_id:
        raise ValueError(f"{where}: sensor_id must be a non-empty string, got {sensor_id!r}")
    noise = None
    if d.get("noise") is not None:
        nd = d["noise"]
        if not isinstance(nd, dict) or set(nd) - {"sigma0", "k"}:
            raise ValueError(f"{where}: noise must be an object with keys sigma0, k (metres), got {nd!r}")
        try:
            noise = NoiseModel(**nd)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    seq = d.get("seq", 0)
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise ValueError(f"{where}: seq must be an integer >= 0, got {seq!r}")
    stamp = d.get("stamp", 0.0)
    if isinstance(stamp, bool) or not isinstance(stamp, int | float) or not math.isfinite(stamp):
        raise ValueError(f"{where}: stamp must be a finite number of seconds, got {stamp!r}")
    pose = pose.copy()
    pose.flags.writeable = False
    return Camera(
        width=size["width"],
        height=size["height"],
        fx=fx,
        fy=fy,
        cx=cx,
        cy=cy,
        depth_scale=scale,
        world_M_sensor=pose,
        sensor_id=sensor_id,
        noise=noise,
        seq=int(seq),
        stamp=float(stamp),
    )


def camera_to_dict(cam: Camera) -> dict:
    """The camera file's JSON object for ``cam`` (plain Python numbers and lists)."""
    d = {
        "width": int(cam.width),
        "height": int(cam.height),
        "fx": float(cam.fx),
        "fy": float(cam.fy),
        "cx": float(cam.cx),
        "cy": float(cam.cy),
        "depth_scale": float(cam.depth_scale),
        "world_M_sensor": np.asarray(cam.world_M_sensor, dtype=np.float64).tolist(),
        "sensor_id": cam.sensor_id,
    }
    if cam.noise is not None:
        d["noise"] = {"sigma0": float(cam.noise.sigma0), "k": float(cam.noise.k)}
    if cam.seq:
        d["seq"] = int(cam.seq)
    if cam.stamp:
        d["stamp"] = float(cam.stamp)
    return d


def camera_of_view(view: RangeView, depth_scale: float = 0.001) -> Camera:
    """The :class:`Camera` describing ``view`` (its intrinsics, size, pose, sensor id and noise)."""
    h, w = view.shape
    return Camera(
        width=w,
        height=h,
        fx=view.fx,
        fy=view.fy,
        cx=view.cx,
        cy=view.cy,
        depth_scale=float(depth_scale),
        world_M_sensor=np.array(view.world_M_sensor),
        sensor_id=view.sensor_id,
        noise=view.noise,
        seq=view.seq,
        stamp=view.stamp,
    )


def read_camera(path: str | Path) -> Camera:
    """Read and validate a camera file; raises ``ValueError`` naming the file and the problem."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"camera file not found: {str(p)!r}")
    try:
        d = json.loads(p.read_text())
    except UnicodeDecodeError:
        raise ValueError(f"{p}: camera file is not text (expected JSON)") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: camera file is not valid JSON: {e}") from None
    return camera_from_dict(d, where=str(p))


def write_camera(path: str | Path, cam: Camera) -> Path:
    """Write ``cam`` as a camera file (JSON); returns the path."""
    p = Path(path)
    p.write_text(json.dumps(camera_to_dict(cam), indent=1) + "\n")
    return p


# -- PNG ----------------------------------------------------------------------------------------------


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def write_png(path: str | Path, image: np.ndarray, *, level: int = 6) -> Path:
    """Write an image as PNG with zlib (no imaging library).

    Parameters
    ----------
    image : (H, W) uint8 or uint16 greyscale, or (H, W, 3) uint8 RGB, or (H, W, 4) uint8 RGBA
    level : zlib compression level 0-9
    """
    a = np.asarray(image)
    if a.ndim == 2:
        colour, channels = 0, 1
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        colour, channels = (2 if a.shape[2] == 3 else 6), a.shape[2]
    else:
        raise ValueError(f"image must have shape (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.dtype == np.uint8:
        depth = 8
    elif a.dtype == np.uint16 and channels == 1:
        depth = 16
    else:
        raise ValueError(f"image must be uint8 (or uint16 greyscale), got {a.dtype}, {channels} channel(s)")
    h, w = a.shape[:2]
    if h < 1 or w < 1:
        raise ValueError(f"image is empty: shape {a.shape}")
    rows = a.astype(">u2" if depth == 16 else np.uint8).reshape(h, -1).view(np.uint8)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1)  # filter type 0 on every row
    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    data = _PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw.tobytes(), level))
    p = Path(path)
    p.write_bytes(data + _chunk(b"IEND", b""))
    return p


def png_header(data: bytes, where: str = "PNG") -> dict:
    """Parse and check a PNG's chunk structure; return its header.

    Checks the signature, every chunk's length and CRC, the presence of IHDR, IDAT and IEND, and that the
    image data decompresses to exactly the size the header announces. Returns a dict with ``width,
    height, bit_depth, colour_type, channels, interlace, raw`` (the decompressed, still filtered rows,
    bytes). Raises ``ValueError`` prefixed with ``where`` for a file that is not a PNG, truncated or
    corrupt.
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError(f"{where}: not a PNG file (bad signature)")
    pos, ihdr, idat, ended = len(_PNG_SIGNATURE), None, [], False
    while pos < len(data):  # loop over chunks (a handful), not pixels
        if pos + 12 > len(data):
            raise ValueError(f"{where}: PNG is truncated (incomplete chunk at byte {pos})")
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        tag = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if len(body) < length or pos + 12 + length > len(data):
            raise ValueError(f"{where}: PNG is truncated (chunk {tag!r} needs {length} bytes)")
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        if zlib.crc32(tag + body) & 0xFFFFFFFF != crc:
            raise ValueError(f"{where}: PNG is corrupt (CRC mismatch in chunk {tag!r})")
        if tag == b"IHDR":
            if length != 13:
                raise ValueError(f"{where}: PNG is corrupt (IHDR of {length} bytes)")
            ihdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            ended = True
            break
        pos += 12 + length
    if ihdr is None:
        raise ValueError(f"{where}: PNG is corrupt (no IHDR header)")
    if not ended:
        raise ValueError(f"{where}: PNG is truncated (no IEND chunk)")
    if not idat:
        raise ValueError(f"{where}: PNG has no image data (no IDAT chunk)")
    w, h, bit_depth, colour, _, _, interlace = ihdr
    if colour not in _COLOUR_TYPES:
        raise ValueError(f"{where}: PNG has an invalid colour type {colour}")
    channels = _CHANNELS[colour]
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        raise ValueError(f"{where}: PNG image data is corrupt ({e})") from None
    if interlace == 0:
        expect = h * (1 + (w * channels * bit_depth + 7) // 8)
        if len(raw) != expect:
            raise ValueError(f"{where}: PNG image data has {len(raw)} bytes, the header announces {expect}")
    return {
        "width": w,
        "height": h,
        "bit_depth": bit_depth,
        "colour_type": colour,
        "channels": channels,
        "interlace": interlace,
        "raw": raw,
    }


def _describe(header: dict) -> str:
    return f"{header['bit_depth']}-bit {_COLOUR_TYPES[header['colour_type']]}"


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG to an array: (H, W) or (H, W, C), uint8 or uint16 (as the file stores it).

    Images written with filter type 0 on every row (as :func:`write_png` does) are decoded in numpy;
    others (adaptive filters, interlacing) are decoded by Open3D's reader after the checks of
    :func:`png_header`.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"image file not found: {str(p)!r}")
    hd = png_header(p.read_bytes(), where=str(p))
    if hd["bit_depth"] not in (8, 16) or hd["colour_type"] == 3:
        raise ValueError(f"{p}: {_describe(hd)} PNG is not supported (need 8- or 16-bit, no palette)")
    h, w, c = hd["height"], hd["width"], hd["channels"]
    dtype = np.dtype(">u2") if hd["bit_depth"] == 16 else np.dtype(np.uint8)
    if hd["interlace"] == 0:
        rows = np.frombuffer(hd["raw"], np.uint8).reshape(h, -1)
        if not rows[:, 0].any():
            a = rows[:, 1:].copy().view(dtype).reshape((h, w, c) if c > 1 else (h, w))
            return a.astype(dtype.newbyteorder("="))
    import open3d as o3d  # adaptive filters: libpng through Open3D

    img = np.asarray(o3d.io.read_image(str(p)))
    if img.shape[:2] != (h, w):
        raise ValueError(f"{p}: PNG could not be decoded")
    return img.copy()


# -- depth --------------------------------------------------------------------------------------------


def read_depth(path: str | Path, *, depth_scale: float = 0.001) -> np.ndarray:
    """Read a depth image to (H, W) float32 metres, 0 where there is no return.

    Parameters
    ----------
    path : a ``.png`` (16-bit greyscale, units of ``depth_scale`` metres) or ``.npy`` (float32/float64
        metres with 0 or NaN for no return, or uint16 units of ``depth_scale``)
    depth_scale : metres per unit of integer depth (0.001 = millimetres)
    """
    p = Path(path)
    if not (isinstance(depth_scale, int | float) and math.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError(f"depth_scale must be a finite number > 0 (metres per unit), got {depth_scale!r}")
    if not p.is_file():
        raise ValueError(f"depth file not found: {str(p)!r}")
    suffix = p.suffix.lower()
    if suffix == ".png":
        hd = png_header(p.read_bytes(), where=str(p))
        if hd["bit_depth"] != 16 or hd["colour_type"] != 0:
            raise ValueError(
                f"{p}: depth PNG must be 16-bit greyscale (depth in units of {depth_scale:g} m), "
                f"this file is {_describe(hd)}; an 8-bit or colour image is a picture of depth, not depth"
            )
        units = read_png(p)
        return (units.astype(np.float64) * depth_scale).astype(np.float32)
    if suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise ValueError(f"{p}: not a readable .npy array ({e})") from None
        if a.ndim != 2:
            raise ValueError(f"{p}: depth array must be 2-D (H, W), got shape {a.shape}")
        if a.dtype in (np.float32, np.float64):
            d = a.astype(np.float32)
            if np.isinf(d).any():
                raise ValueError(f"{p}: depth contains infinite values (use 0 or NaN for no return)")
            if (d < 0).any():
                raise ValueError(f"{p}: depth contains negative values")
            return np.where(np.isfinite(d), d, np.float32(0))
        if a.dtype.kind in "ui" and a.dtype.itemsize >= 2:
            if a.dtype.kind == "i" and (a < 0).any():
                raise ValueError(f"{p}: integer depth contains negative values")
            return (a.astype(np.float64) * depth_scale).astype(np.float32)
        raise ValueError(f"{p}: depth array must be float32 metres or uint16 units, got dtype {a.dtype}")
    raise ValueError(f"{p}: unknown depth file type {suffix!r} (use .png for 16-bit depth or .npy)")


def write_depth(path: str | Path, depth: np.ndarray, *, depth_scale: float = 0.001) -> Path:
    """Write (H, W) depth in metres (0 or NaN = no return) as ``.png`` (16-bit units) or ``.npy`` (float32).

    A PNG rounds to the nearest unit of ``depth_scale`` metres; depths beyond ``65535 * depth_scale``
    raise ``ValueError`` (choose a larger scale).
    """
    p = Path(path)
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D image (H, W), got shape {d.shape}")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    suffix = p.suffix.lower()
    if suffix == ".npy":
        np.save(p, d.astype(np.float32), allow_pickle=False)
        return p
    if suffix == ".png":
        units = np.rint(d / depth_scale)
        if units.max() > 65535:
            raise ValueError(
                f"depth up to {d.max():.3f} m does not fit a 16-bit PNG at depth_scale {depth_scale:g} m "
                f"(maximum {65535 * depth_scale:.3f} m): use a larger depth_scale"
            )
        return write_png(p, units.astype(np.uint16))
    raise ValueError(f"{p}: unknown depth file type {suffix!r} (use .png or .npy)")


def read_view(
    depth_path: str | Path,
    camera: str | Path | Camera,
    *,
    sensor_id: str | None = None,
    seq: int | None = None,
    stamp: float | None = None,
) -> RangeView:
    """Read one range view from a depth file and a camera file (or :class:`Camera`).

    ``sensor_id``, ``seq`` and ``stamp`` override the camera file's. Raises ``ValueError`` naming the
    file and the problem, including a size mismatch between the image and the camera file.
    """
    cam = camera if isinstance(camera, Camera) else read_camera(camera)
    depth = read_depth(depth_path, depth_scale=cam.depth_scale)
    if depth.shape != (cam.height, cam.width):
        raise ValueError(
            f"{depth_path}: image is {depth.shape[1]}x{depth.shape[0]} pixels but the camera file says "
            f"width {cam.width}, height {cam.height}"
        )
    try:
        return RangeView.create(
            depth,
            cam.fx,
            cam.fy,
            cam.cx,
            cam.cy,
            cam.world_M_sensor,
            sensor_id if sensor_id is not None else cam.sensor_id,
            seq=cam.seq if seq is None else seq,
            stamp=cam.stamp if stamp is None else stamp,
            noise=cam.noise,
        )
    except ValueError as e:
        raise ValueError(f"{depth_path}: {e}") from None


def write_view(
    view: RangeView, depth_path: str | Path, camera_path: str | Path, *, depth_scale: float = 0.001
) -> tuple[Path, Path]:
    """Write a view as a depth file (``.png`` or ``.npy`` by extension) and a camera file."""
    d = write_depth(depth_path, view.depth, depth_scale=depth_scale)
    c = write_camera(camera_path, camera_of_view(view, depth_scale))
    return d, c


def record_view(
    view: RangeView, directory: str | Path, *, fmt: str = "png", depth_scale: float = 0.001
) -> tuple[Path, Path]:
    """Write ``view`` into ``directory`` as ``<sensor>_<seq:06d>.<fmt>`` plus ``<sensor>_<seq:06d>.json``.

    ``fmt`` is ``"png"`` (16-bit units of ``depth_scale``) or ``"npy"`` (float32 metres). The directory is
    created when missing. Returns the two paths.
    """
    if fmt not in ("png", "npy"):
        raise ValueError(f"fmt must be 'png' or 'npy', got {fmt!r}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{view.sensor_id}_{view.seq:06d}"
    return write_view(view, out / f"{stem}.{fmt}", out / f"{stem}.json", depth_scale=depth_scale)
