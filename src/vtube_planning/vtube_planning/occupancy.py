"""Occupancy maps in nav2 ``map_server`` format: a YAML file and a PGM or PNG image.

Room: pure maths and file reading (no ROS). The YAML keys are ``map_server``'s: ``image``
(relative to the YAML file), ``resolution`` [m/cell], ``origin`` ``[x, y, yaw]`` (the pose
of the image's lower-left corner [m, m, rad]), ``negate``, ``occupied_thresh``,
``free_thresh`` and ``mode`` (``trinary`` or ``scale``). As in ``map_server``, a pixel's
occupancy is ``(255 - v) / 255`` (``v / 255`` with ``negate``, colour channels averaged):
above ``occupied_thresh`` it is occupied, below ``free_thresh`` free, and in between unknown
(``trinary``) or partly occupied (``scale``). Anything not free is blocked for planning, and
so is the space off the map. The image's top row is the map's far edge (largest y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml


class MapError(ValueError):
    """A map file that cannot be read; the message names the file, the key and the value."""


@dataclass(frozen=True)
class OccupancyMap:
    """A map as blocked cells.

    Attributes:
        blocked: ``(rows, cols)`` bool; row 0 is the row at the origin (the image's bottom).
        resolution: Cell size [m].
        origin: ``(x, y, yaw)`` of the corner of cell ``(0, 0)`` in the map frame [m, rad].
        source: The YAML file.
    """

    blocked: np.ndarray
    resolution: float
    origin: tuple[float, float, float]
    source: str = "<memory>"

    @property
    def shape(self) -> tuple[int, int]:
        return self.blocked.shape

    def _rotation(self) -> np.ndarray:
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        return np.array([[c, -s], [s, c]])

    def to_local(self, points) -> np.ndarray:
        """World points ``(..., 2)`` [m] in the map's own axes, from its corner [m]."""
        p = np.asarray(points, float) - np.array(self.origin[:2])
        return p @ self._rotation()

    def to_world(self, local) -> np.ndarray:
        """Map-axis points ``(..., 2)`` [m] in the world [m]."""
        return np.asarray(local, float) @ self._rotation().T + np.array(self.origin[:2])

    def cell_of(self, points) -> tuple[np.ndarray, np.ndarray]:
        """``(row, col)`` integer indices of world points (may be off the map)."""
        local = self.to_local(points) / self.resolution
        return np.floor(local[..., 1]).astype(int), np.floor(local[..., 0]).astype(int)

    def on_map(self, points) -> np.ndarray:
        rows, cols = self.cell_of(points)
        return (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])

    def is_blocked(self, points) -> np.ndarray:
        """Whether world points fall on blocked cells or off the map."""
        rows, cols = self.cell_of(points)
        inside = self.on_map(points)
        out = np.ones(rows.shape, bool)
        out[inside] = self.blocked[rows[inside], cols[inside]]
        return out

    def extent(self) -> tuple[float, float]:
        """Width and height of the map [m]."""
        return self.shape[1] * self.resolution, self.shape[0] * self.resolution


KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"}
OPTIONAL = {"mode"}
MODES = ("trinary", "scale")


def quad_is_free(occ: OccupancyMap, quad: np.ndarray) -> bool:
    """Whether no blocked cell (nor the map's outside) overlaps the convex quadrangle
    ``(4, 2)`` [m] (counter-clockwise): every cell whose centre lies within half a cell
    diagonal of it is checked, a superset of the cells it overlaps."""
    local = occ.to_local(quad) / occ.resolution
    pad = math.sqrt(0.5)
    lo = np.floor(local.min(axis=0) - pad).astype(int)
    hi = np.ceil(local.max(axis=0) + pad).astype(int)
    if lo.min() < 0 or hi[0] > occ.shape[1] or hi[1] > occ.shape[0]:
        return False
    xs, ys = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5)
    centres = np.stack([xs.ravel(), ys.ravel()], axis=1)
    edges = np.roll(local, -1, axis=0) - local
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    outside = ((centres[:, None, :] - local[None]) * normals[None]).sum(axis=2).max(axis=1)
    near = outside <= pad
    cells = occ.blocked[lo[1]:hi[1], lo[0]:hi[0]].ravel()
    return not (cells & near).any()


def _number(path, key, value, low, high, low_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value) or value < low or value > high or (low_open and value == low):
        bound = f"({low:g}, {high:g}]" if low_open else f"[{low:g}, {high:g}]"
        raise MapError(f"{path}: {key}: must be a number in {bound}, got {value!r}")
    return float(value)


def read_map(path) -> OccupancyMap:
    """Read a ``map_server`` map (YAML and image).

    Raises:
        MapError: unreadable or malformed YAML, a missing or unknown key, a value out of
            range, or an image that cannot be read.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise MapError(f"{path}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise MapError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise MapError(f"{path}: must be a mapping of map_server keys, got {data!r}")
    missing = sorted(KEYS - set(data))
    if missing:
        raise MapError(f"{path}: missing key {missing[0]!r} (map_server needs "
                       f"{', '.join(sorted(KEYS))})")
    unknown = sorted(set(data) - KEYS - OPTIONAL)
    if unknown:
        raise MapError(f"{path}: unknown key {unknown[0]!r}")
    resolution = _number(path, "resolution", data["resolution"], 0.0, 1e3, low_open=True)
    origin = data["origin"]
    if not (isinstance(origin, list) and len(origin) == 3):
        raise MapError(f"{path}: origin: must be [x, y, yaw], got {origin!r}")
    origin = tuple(_number(path, f"origin[{i}]", v, -1e9, 1e9) for i, v in enumerate(origin))
    occupied = _number(path, "occupied_thresh", data["occupied_thresh"], 0.0, 1.0)
    free = _number(path, "free_thresh", data["free_thresh"], 0.0, 1.0)
    if not free < occupied:
        raise MapError(f"{path}: free_thresh ({free:g}) must be below occupied_thresh "
                       f"({occupied:g})")
    negate = data["negate"]
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapError(f"{path}: negate: must be 0 or 1, got {negate!r}")
    mode = data.get("mode", "trinary")
    if mode not in MODES:
        raise MapError(f"{path}: mode: must be one of {', '.join(MODES)}, got {mode!r}")
    if not isinstance(data["image"], str):
        raise MapError(f"{path}: image: must be a file name, got {data['image']!r}")
    image = path.parent / data["image"]
    pixels = _read_image(path, image)
    occupancy = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    # trinary and scale agree on what is free; neither's non-free cells may be flown through.
    blocked = ~(occupancy < free)
    return OccupancyMap(np.flipud(blocked).copy(), resolution, origin, str(path))


def _read_image(path: Path, image: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image) as im:
            plain = im.convert(im.mode[:-1]) if im.mode in ("RGBA", "LA") else im
            pixels = np.asarray(plain, dtype=float)
    except FileNotFoundError:
        raise MapError(f"{path}: image: {image} does not exist") from None
    except (OSError, UnidentifiedImageError) as exc:
        raise MapError(f"{path}: image: cannot read {image} ({exc})") from None
    if pixels.ndim == 3:
        pixels = pixels.mean(axis=2)
    if pixels.ndim != 2 or min(pixels.shape) < 2:
        raise MapError(f"{path}: image: {image} is not a 2-D image (shape {pixels.shape})")
    if pixels.max() > 255:  # 16-bit images: to 8 bits, as map_server does
        pixels = pixels / 257.0
    return pixels


def write_map(path, blocked_rows_top_first: np.ndarray, resolution: float,
              origin=(0.0, 0.0, 0.0), negate: bool = False, unknown=None,
              image_name: str | None = None) -> Path:
    """Write a map in ``map_server`` format (for tests and benchmarks): black occupied,
    white free, grey (205) unknown. Rows are given top first, as in the image."""
    from PIL import Image

    path = Path(path)
    pixels = np.where(blocked_rows_top_first, 0, 254).astype(np.uint8)
    if unknown is not None:
        pixels[unknown] = 205
    if negate:
        pixels = 255 - pixels
    image_name = image_name or path.with_suffix(".pgm").name
    Image.fromarray(pixels).save(path.parent / image_name)
    path.write_text(yaml.safe_dump({
        "image": image_name, "mode": "trinary", "resolution": float(resolution),
        "origin": [float(x) for x in origin], "negate": int(negate),
        "occupied_thresh": 0.65, "free_thresh": 0.196}, sort_keys=False))
    return path
