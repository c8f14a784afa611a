"""Test tracks: centre line, width, start/end marks and the friction-angle field phi(z).

A track (paper Section IV-B, Fig 5) is a strip of soft soil of constant width laid along a
centre line built from straight and circular segments. Its internal friction angle varies with
the track position ``z`` (arc length along the centre line, m) between 0.50 and 0.95 rad; the
low-phi stretches are the sand traps. Off the strip lies the landmark zone (leaving the strip
is an event). Tracks are TOML files (``configs/tracks/*.toml``), so a user adds one without code.

The wheels read phi from a :class:`FrictionField`: a ``cell_m`` raster over the track's bounding
box (plus a 3 m margin) that exists only as the tiles that were asked for. The rover asks for
the tiles around itself before each step, so memory grows with the ground covered, never with
the bounding box (a 1 km track or an arc of radius 200 m cost what a 10 m one does).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numba import njit
from pydantic import Field, model_validator
from scipy.spatial import cKDTree

from delaycomp.config import ConfigError, StrictModel, load_toml, resolve_config

__all__ = ["RUN_UP_M", "TrackSpec", "SandTrap", "Segment", "Track", "FrictionField", "load_track",
           "phi_lookup", "point_index", "project_near", "PHI_MIN_RAD", "PHI_MAX_RAD"]

#: Bounds of the friction-angle field (paper Section IV-B: 0.50 rad <= phi(z) <= 0.95 rad).
PHI_MIN_RAD = 0.50
PHI_MAX_RAD = 0.95
#: Largest length in a track file, m (a 100 km traverse; refuses typing slips such as 1e300).
MAX_LENGTH_M = 1e5
#: Where every run starts: the rover at rest this far (m) before the start mark (delaycomp's
#: choice, not the paper's: the rover starts off the timed stretch).
RUN_UP_M = 0.3
#: Largest width or lateral offset in a track file, m.
MAX_WIDTH_M = 100.0


class Segment(StrictModel):
    """One piece of centre line: a straight or a circular arc (angle > 0 turns left)."""

    kind: Literal["straight", "arc"]
    length_m: float | None = Field(default=None, gt=0, le=MAX_LENGTH_M)
    radius_m: float | None = Field(default=None, ge=0.05, le=MAX_LENGTH_M)
    angle_deg: float | None = Field(default=None, ge=-360, le=360)

    @model_validator(mode="after")
    def _fields_for_kind(self) -> Segment:
        if self.kind == "straight" and self.length_m is None:
            raise ValueError("a straight segment needs length_m")
        if self.kind == "arc" and (self.radius_m is None or self.angle_deg is None):
            raise ValueError("an arc segment needs radius_m and angle_deg")
        return self


class SandTrap(StrictModel):
    """A stretch of low friction angle centred at track position ``z_m``.

    phi falls from the track's base value to ``phi_rad`` over a cosine taper of ``taper_m``
    on each side of a core of length ``length_m``; ``offset_m`` limits it laterally to
    ``|d - offset_m| <= half_width_m`` (default: the whole width).
    """

    z_m: float = Field(ge=0, le=MAX_LENGTH_M)
    length_m: float = Field(gt=0, le=MAX_LENGTH_M)
    taper_m: float = Field(default=0.3, ge=0, le=MAX_LENGTH_M)
    phi_rad: float = Field(ge=PHI_MIN_RAD, le=PHI_MAX_RAD)
    offset_m: float = Field(default=0.0, ge=-MAX_WIDTH_M, le=MAX_WIDTH_M)
    half_width_m: float = Field(default=10.0, gt=0, le=MAX_WIDTH_M)


class TrackSpec(StrictModel):
    name: str
    description: str = ""
    width_m: float = Field(default=2.0, gt=0, le=MAX_WIDTH_M)
    start_z_m: float = Field(default=0.5, ge=0, le=MAX_LENGTH_M)
    end_margin_m: float = Field(default=0.5, ge=0, le=MAX_LENGTH_M)
    phi_base_rad: float = Field(ge=PHI_MIN_RAD, le=PHI_MAX_RAD)
    phi_outside_rad: float = Field(ge=0.3, le=1.2)
    start_heading_deg: float = Field(default=0.0, ge=-360, le=360)
    segment: list[Segment] = Field(min_length=1)
    sand_trap: list[SandTrap] = Field(default_factory=list)


class FrictionField:
    """The phi field on a ``cell_m`` raster, built tile by tile where it is needed.

    The raster covers the centre line's bounding box plus ``margin_m`` on every side: cell
    ``(ix, iy)`` sits at ``origin + cell_m (ix, iy)`` and holds phi at the cell's projection on
    the centre line (nearest centre-line point; outside the strip ``phi_outside_rad``). Cells
    are computed in square tiles of :attr:`TILE` cells the first time :meth:`prepare` covers
    them and are then kept; a cell's value does not depend on when or with which others it was
    computed. :func:`phi_lookup` reads the field (bilinear) in numba code.

    Attributes
    ----------
    origin_m : tuple of float
        Position of cell (0, 0), m.
    cell_m : float
        Cell size, m.
    shape : tuple of int
        Cells of the whole raster, ``(nx, ny)`` (never allocated as a whole).
    """

    TILE = 32  #: cells per tile side (0.64 m at 2 cm)

    def __init__(self, spec: TrackSpec, xy: np.ndarray, z: np.ndarray, heading: np.ndarray,
                 cell_m: float, margin_m: float = 3.0) -> None:
        self._spec, self._xy, self._z, self._heading = spec, xy, z, heading
        self._tree = cKDTree(xy)
        x0, y0 = xy.min(axis=0) - margin_m
        x1, y1 = xy.max(axis=0) + margin_m
        nx = int(math.ceil((x1 - x0) / cell_m)) + 1
        ny = int(math.ceil((y1 - y0) / cell_m)) + 1
        self.origin_m, self.cell_m, self.shape = (float(x0), float(y0)), cell_m, (nx, ny)
        self._tiles_y = -(-ny // self.TILE)
        t = self.TILE
        self.meta = np.array([x0, y0, cell_m, spec.phi_outside_rad, nx, ny, t, self._tiles_y])
        self.keys = np.zeros(0, dtype=np.int64)  # sorted tile keys tx * tiles_y + ty
        self.slots = np.zeros(0, dtype=np.int64)  # row of each key's tile in data
        self.data = np.zeros((0, t, t))
        self._args = (self.meta, self.keys, self.slots, self.data)  # :meth:`args`
        self._last_square = (0.0, 0.0, -math.inf)  # (x, y, half-side) of the last prepare

    @property
    def n_tiles(self) -> int:
        """Tiles computed so far."""
        return len(self.keys)

    @property
    def nbytes(self) -> int:
        """Memory held by the field's arrays (tiles, keys, KD-tree points), bytes."""
        return (self.data.nbytes + self.keys.nbytes + self.slots.nbytes + self.meta.nbytes
                + self._tree.data.nbytes + self._tree.indices.nbytes)

    def args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(meta, keys, slots, data)``, the first arguments of :func:`phi_lookup` (valid
        until the next :meth:`prepare`)."""
        return self._args

    def evaluate(self, x_m: np.ndarray, y_m: np.ndarray, within_m: float = math.inf
                 ) -> tuple[np.ndarray, np.ndarray]:
        """phi (rad) at points by their nearest centre-line point, and whether each point lies
        on the strip. Points farther than ``within_m`` (m) from the centre line are taken as
        off the strip (a faster search; beyond its ends the strip's edges run on)."""
        xy, heading = self._xy, self._heading
        dist, i = self._tree.query(np.column_stack([x_m, y_m]), distance_upper_bound=within_m)
        near = np.isfinite(dist)
        i = np.where(near, i, 0)
        c, s = np.cos(heading[i]), np.sin(heading[i])
        dx, dy = x_m - xy[i, 0], y_m - xy[i, 1]
        z_near = self._z[i] + c * dx + s * dy
        d_near = np.where(near, -s * dx + c * dy, np.inf)
        return (_phi_field(self._spec, z_near, d_near),
                np.abs(d_near) <= 0.5 * self._spec.width_m)

    def prepare(self, x_m: float, y_m: float, radius_m: float) -> None:
        """Compute every missing tile that meets the square of half-side ``radius_m`` (m)
        around ``(x_m, y_m)``.

        It prepares one tile more on every side than asked, so that the next calls of a
        slowly moving rover find their square covered and return at once.
        """
        last = self._last_square
        if abs(x_m - last[0]) + radius_m <= last[2] and abs(y_m - last[1]) + radius_m <= last[2]:
            return
        (x0, y0), cell, t = self.origin_m, self.cell_m, self.TILE
        self._last_square = (x_m, y_m, radius_m + t * cell)
        radius_m += t * cell
        n_tx = -(-self.shape[0] // t)
        lo_x = max(int((x_m - radius_m - x0) / cell) // t, 0)
        hi_x = min(int((x_m + radius_m - x0) / cell) // t, n_tx - 1)
        lo_y = max(int((y_m - radius_m - y0) / cell) // t, 0)
        hi_y = min(int((y_m + radius_m - y0) / cell) // t, self._tiles_y - 1)
        if lo_x > hi_x or lo_y > hi_y:
            return
        tiles = np.array([(tx, ty) for tx in range(lo_x, hi_x + 1)
                          for ty in range(lo_y, hi_y + 1)], dtype=np.int64)
        keys = tiles[:, 0] * self._tiles_y + tiles[:, 1]
        pos = np.searchsorted(self.keys, keys)
        known = (pos < len(self.keys)) & (self.keys[np.minimum(pos, len(self.keys) - 1)]
                                          == keys) if len(self.keys) else np.zeros(len(keys), bool)
        if not known.all():
            self._add(tiles[~known], keys[~known])

    def _add(self, tiles: np.ndarray, keys: np.ndarray) -> None:
        t, (nx, ny), (x0, y0), cell = self.TILE, self.shape, self.origin_m, self.cell_m
        cells, shape = np.arange(t), (len(tiles), t, t)
        ix = np.broadcast_to(tiles[:, 0, None, None] * t + cells[:, None], shape)
        iy = np.broadcast_to(tiles[:, 1, None, None] * t + cells[None, :], shape)
        inside = (ix < nx) & (iy < ny)  # the last tiles of a row or column stick out
        new = np.full(ix.shape, self._spec.phi_outside_rad)
        new[inside], _ = self.evaluate(x0 + cell * ix[inside], y0 + cell * iy[inside])
        n = len(self.keys)
        if n + len(tiles) > len(self.data):  # grow by doubling: amortised O(1) per tile
            grown = np.empty((max(2 * len(self.data), n + len(tiles), 16), t, t))
            grown[:n] = self.data[:n]
            self.data = grown
        self.data[n:n + len(tiles)] = new
        order = np.argsort(np.concatenate([self.keys, keys]), kind="stable")
        self.keys = np.concatenate([self.keys, keys])[order]
        self.slots = np.concatenate([self.slots, np.arange(n, n + len(tiles))])[order]
        self._args = (self.meta, self.keys, self.slots, self.data[:len(self.keys)])

    def image(self, max_cells: int = 250_000) -> tuple[np.ndarray, np.ndarray, tuple]:
        """The field over the whole raster for plots, on cells coarsened so there are at most
        about ``max_cells``: ``(phi, on_strip, (x_min, x_max, y_min, y_max))``."""
        nx, ny = self.shape
        step = max(1, math.ceil(math.sqrt(nx * ny / max_cells)))
        (x0, y0), cell = self.origin_m, self.cell_m * step
        gx = x0 + cell * np.arange(-(-nx // step))
        gy = y0 + cell * np.arange(-(-ny // step))
        px, py = np.meshgrid(gx, gy, indexing="ij")
        phi, on = self.evaluate(px.ravel(), py.ravel(), 0.5 * self._spec.width_m + 1.0)
        extent = (x0, x0 + len(gx) * cell, y0, y0 + len(gy) * cell)
        return phi.reshape(px.shape), on.reshape(px.shape), extent


@dataclass(frozen=True)
class Track:
    """A track resolved into a dense centre line and its friction field.

    Attributes
    ----------
    centre_xy_m : (n, 2) array
        Centre-line points, every ``ds_m`` along the arc length.
    z_m : (n,) array
        Arc length of each centre-line point, m.
    heading_rad : (n,) array
        Direction of the centre line at each point (counter-clockwise from +x), rad.
    curvature_1pm : (n,) array
        Signed curvature, 1/m (> 0 turning left).
    field : FrictionField
        phi as the wheels read it (:func:`phi_lookup`).
    """

    spec: TrackSpec
    centre_xy_m: np.ndarray
    z_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    ds_m: float
    field: FrictionField

    def __post_init__(self) -> None:
        # (x, y, heading) tuples: the operator model looks points up every tick.
        object.__setattr__(self, "_points", list(zip(*(a.tolist() for a in (
            self.centre_xy_m[:, 0], self.centre_xy_m[:, 1], self.heading_rad)), strict=True)))

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def half_width_m(self) -> float:
        return 0.5 * self.spec.width_m

    @property
    def length_m(self) -> float:
        return float(self.z_m[-1])

    @property
    def start_z_m(self) -> float:
        return self.spec.start_z_m

    @property
    def run_start_z_m(self) -> float:
        """Arc length (m) where a run starts: :data:`RUN_UP_M` before the start mark."""
        return self.spec.start_z_m - RUN_UP_M

    @property
    def run_start_pose(self) -> tuple[float, float, float]:
        """Where a run starts, ``(x m, y m, heading rad)``: the centre line at
        :attr:`run_start_z_m` (the one start pose of every runner)."""
        return self.point_at(self.run_start_z_m)

    @property
    def end_z_m(self) -> float:
        return self.length_m - self.spec.end_margin_m

    def point_at(self, z_m: float) -> tuple[float, float, float]:
        """Centre-line ``(x, y, heading)`` at track position ``z_m`` (clamped to the track)."""
        return self._points[point_index(z_m, self.ds_m, len(self.z_m))]

    def project(self, x_m: float, y_m: float, z_hint_m: float | None = None,
                window_m: float = 3.0) -> tuple[float, float]:
        """Track position ``z`` and signed lateral offset ``d`` (> 0 left) of a point.

        ``z_hint_m`` restricts the search to ``window_m`` around a previous answer, which
        keeps the projection on the right branch where the track passes close to itself.
        """
        return project_near(self.centre_xy_m, self.heading_rad, self.z_m, self.ds_m, x_m, y_m,
                            math.nan if z_hint_m is None else z_hint_m, window_m)

    def phi_at(self, z_m: np.ndarray | float, d_m: np.ndarray | float) -> np.ndarray:
        """Friction angle (rad) at track position ``z_m`` and lateral offset ``d_m``."""
        return _phi_field(self.spec, z_m, d_m)

    def phi_under(self, x_m: float, y_m: float) -> float:
        """Friction angle (rad) at a point as the wheels read it (:func:`phi_lookup`)."""
        self.field.prepare(x_m, y_m, 2.0 * self.field.cell_m)
        return phi_lookup(*self.field.args(), x_m, y_m)

    def in_trap(self, z_m: np.ndarray, d_m: np.ndarray, margin_rad: float = 0.05) -> np.ndarray:
        """True where phi is at least ``margin_rad`` below the base value (inside a trap)."""
        return self.phi_at(z_m, d_m) < self.spec.phi_base_rad - margin_rad


def _phi_field(spec: TrackSpec, z_m: np.ndarray | float, d_m: np.ndarray | float) -> np.ndarray:
    """phi (rad) at track position ``z_m`` and lateral offset ``d_m`` (sand-trap tapers)."""
    z = np.asarray(z_m, dtype=float)
    d = np.asarray(d_m, dtype=float)
    phi = np.full(np.broadcast(z, d).shape, spec.phi_base_rad)
    for trap in spec.sand_trap:
        dist = np.abs(z - trap.z_m) - 0.5 * trap.length_m
        if trap.taper_m > 0:
            w = np.where(dist <= 0, 1.0,
                         np.where(dist < trap.taper_m,
                                  0.5 * (1 + np.cos(np.pi * dist / trap.taper_m)), 0.0))
        else:
            w = (dist <= 0).astype(float)
        w = w * (np.abs(d - trap.offset_m) <= trap.half_width_m)
        phi = np.minimum(phi, spec.phi_base_rad - w * (spec.phi_base_rad - trap.phi_rad))
    return np.where(np.abs(d) <= 0.5 * spec.width_m, phi, spec.phi_outside_rad)


@njit(cache=True)
def _tile_slot(meta, keys, slots, ix, iy):
    """Row in the tile data of the tile holding cell ``(ix, iy)`` (an error if it was not
    prepared)."""
    t = int(meta[6])
    key = (ix // t) * int(meta[7]) + iy // t
    lo, hi = 0, len(keys)  # binary search of the sorted keys
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    if lo == len(keys) or keys[lo] != key:
        raise ValueError("friction tile not prepared (FrictionField.prepare)")
    return slots[lo]


@njit(cache=True)
def phi_lookup(meta, keys, slots, data, x_m, y_m):
    """phi (rad) at a point, bilinear between the cells of a :class:`FrictionField` (the
    first four arguments are its :meth:`~FrictionField.args`); ``phi_outside_rad`` off the
    raster.

    The tiles around the point must have been prepared.
    """
    fx = (x_m - meta[0]) / meta[2]
    fy = (y_m - meta[1]) / meta[2]
    if fx < 0.0 or fy < 0.0 or fx > meta[4] - 1.001 or fy > meta[5] - 1.001:
        return meta[3]
    ix, iy = int(fx), int(fy)
    tx, ty = fx - ix, fy - iy
    t = int(meta[6])
    jx, jy = ix % t, iy % t
    if jx < t - 1 and jy < t - 1:  # all four cells in one tile (the usual case)
        k = _tile_slot(meta, keys, slots, ix, iy)
        c00, c10 = data[k, jx, jy], data[k, jx + 1, jy]
        c01, c11 = data[k, jx, jy + 1], data[k, jx + 1, jy + 1]
    else:
        kx, ky = (ix + 1) % t, (iy + 1) % t
        c00 = data[_tile_slot(meta, keys, slots, ix, iy), jx, jy]
        c10 = data[_tile_slot(meta, keys, slots, ix + 1, iy), kx, jy]
        c01 = data[_tile_slot(meta, keys, slots, ix, iy + 1), jx, ky]
        c11 = data[_tile_slot(meta, keys, slots, ix + 1, iy + 1), kx, ky]
    return ((1 - tx) * (1 - ty) * c00 + tx * (1 - ty) * c10 + (1 - tx) * ty * c01
            + tx * ty * c11)


@njit(cache=True)
def point_index(z_m, ds_m, n):
    """Index of the centre-line point nearest track position ``z_m`` (m) on a centre line of
    ``n`` points every ``ds_m`` (m), clamped to the track (:meth:`Track.point_at`)."""
    return min(max(round(z_m / ds_m), 0), n - 1)


@njit(cache=True)
def project_near(xy, heading, z, ds_m, x, y, z_hint_m, window_m):
    """:meth:`Track.project` on the track's arrays ``(centre_xy_m, heading_rad, z_m, ds_m)``;
    ``z_hint_m`` NaN: no hint (the whole centre line is searched)."""
    n = len(z)
    lo, hi = 0, n
    if not math.isnan(z_hint_m):
        k = int(z_hint_m / ds_m)
        w = int(window_m / ds_m)
        lo, hi = max(0, k - w), min(n, k + w + 1)
    return _project(xy, heading, z, x, y, lo, hi)


@njit(cache=True)
def _project(xy, heading, z, x, y, lo, hi):
    """Nearest centre-line point in ``[lo, hi)``: track position and lateral offset (> 0 left)."""
    best, i = np.inf, lo
    for j in range(lo, hi):
        dx, dy = x - xy[j, 0], y - xy[j, 1]
        d2 = dx * dx + dy * dy
        if d2 < best:
            best, i = d2, j
    c, s = math.cos(heading[i]), math.sin(heading[i])
    dx, dy = x - xy[i, 0], y - xy[i, 1]
    along = min(max(z[i] + c * dx + s * dy, 0.0), z[-1])
    return along, -s * dx + c * dy


def _centre_line(spec: TrackSpec, ds_m: float) -> tuple[np.ndarray, ...]:
    x, y, h = 0.0, 0.0, math.radians(spec.start_heading_deg)
    xs, ys, hs, ks = [x], [y], [h], [0.0]
    for seg in spec.segment:
        if seg.kind == "straight":
            n = max(1, round(seg.length_m / ds_m))
            step, curv = seg.length_m / n, 0.0
        else:
            arc = seg.radius_m * math.radians(abs(seg.angle_deg))
            n = max(1, round(arc / ds_m))
            step = arc / n
            curv = math.copysign(1.0 / seg.radius_m, seg.angle_deg)
        for _ in range(n):
            hm = h + 0.5 * curv * step  # midpoint rule: exact for arcs
            x += step * math.cos(hm)
            y += step * math.sin(hm)
            h += curv * step
            xs.append(x)
            ys.append(y)
            hs.append(h)
            ks.append(curv)
    xy = np.column_stack([xs, ys])
    z = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return xy, z, np.asarray(hs), np.asarray(ks)


def load_track(name_or_path: str | Path, ds_m: float = 0.02, cell_m: float = 0.02) -> Track:
    """Load a track by packaged name (``"A"``, ``"B"``, ``"C"``) or from a TOML file.

    The wheels read the phi field from a ``cell_m`` raster (:class:`FrictionField`, with a 3 m
    margin of landmark zone) computed tile by tile where the rover goes. Tracks are cached per
    process (keyed on the file's path and modification time).
    """
    path = _track_path(name_or_path)
    return _load_track(path, path.stat().st_mtime_ns, ds_m, cell_m)


def _track_path(name_or_path: str | Path) -> Path:
    return resolve_config("tracks", name_or_path)


@functools.lru_cache(maxsize=16)
def _load_track(path: Path, mtime_ns: int, ds_m: float, cell_m: float) -> Track:
    spec = load_toml(path, TrackSpec)
    geom = _centre_line(spec, ds_m)
    for trap in spec.sand_trap:
        if trap.z_m > geom[1][-1]:
            raise ConfigError(f"{path}: sand_trap.z_m: {trap.z_m} m lies beyond the track end "
                              f"({geom[1][-1]:.2f} m)")
    if spec.start_z_m >= geom[1][-1] - spec.end_margin_m:
        raise ConfigError(f"{path}: start_z_m: start mark lies beyond the end mark")
    xy, z, heading, _ = geom
    return Track(spec, *geom, ds_m, FrictionField(spec, xy, z, heading, cell_m))
