"""Bodies of a case: a role (fluid or wall) and a shape, each shape one small pydantic model.

A case's geometry is a table of named bodies (``[geometry.bodies.NAME]``, see docs/geometry.md).
Every lattice shape answers one question, :meth:`contains`, for an array of points, with an
inclusive boundary: a point within ``tol`` of the surface is inside, so that lattice sites lying
exactly on a face (a tank wall at x = 0, a box from 0 to 0.25 m) are classified the same way on
every machine. The lattice classifier in :mod:`mpsflow.geometry` turns the answers into fluid,
WALL and DUMMY sites; a new shape is one new class here.

Coordinates: x first, the vertical last (y in 2D, z in 3D); in 3D y is the span. Polygons and
polyline files are drawn in the (x, vertical) plane and extruded along y over ``span`` in 3D.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from .motion import MotionSpec

Coordinate = Annotated[float, Field(allow_inf_nan=False)]
Vector = Annotated[list[Coordinate], Field(min_length=2, max_length=3)]
Length = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


def resolve_path(value: str, info: ValidationInfo) -> str:
    """A file path of a case, made absolute against the case file's folder (validation context
    ``base_dir``), so that the resolved case written into a run directory still finds it."""
    path = Path(value).expanduser()
    base = (info.context or {}).get("base_dir") if info is not None else None
    if not path.is_absolute() and base is not None:
        path = Path(base) / path
    return str(path.resolve()) if (path.is_absolute() or base is not None) else str(path)


class _Body(BaseModel):
    """What every body has. ``side`` says where a wall's particle layers go: ``inside`` the
    shape (a solid obstacle, fluid around it) or ``outside`` it (a container, fluid in it)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    role: Literal["fluid", "wall"]
    side: Literal["inside", "outside"] = "inside"
    velocity: Optional[Vector] = Field(None, description="initial velocity [m/s] (fluid)")
    velocity_gradient: Optional[Annotated[list[Vector], Field(min_length=2, max_length=3)]] = (
        Field(None, description="initial velocity gradient G [1/s] (fluid): the velocity is "
              "velocity + G (x - velocity_centre), G[i][j] = du_i/dx_j"))
    velocity_centre: Optional[Vector] = Field(
        None, description="point [m] where the linear field of velocity_gradient is zero")
    motion: Optional[MotionSpec] = Field(None, description="prescribed rigid motion (walls)")

    lattice: ClassVar[bool] = True  # filled on the l0 lattice (False: particles as given)

    @field_validator("file", check_fields=False)
    @classmethod
    def _resolve_file(cls, value: str, info: ValidationInfo) -> str:
        return resolve_path(value, info)

    def vectors(self) -> dict[str, Any]:
        """Fields that must have ``dim`` coordinates (checked by :meth:`check_dimension`)."""
        return {}

    def check_dimension(self, dim: int) -> None:
        for key, value in self.vectors().items():
            if value is not None and len(value) != dim:
                raise ValueError(f"{key}: needs {dim} coordinates when dim = {dim}")
        if self.velocity is not None and len(self.velocity) != dim:
            raise ValueError(f"velocity: needs {dim} components when dim = {dim}")
        if self.motion is not None:
            if self.role != "wall":
                raise ValueError("motion: only a wall body can move")
            self.motion.check_dimension(dim)
        if self.role == "wall" and self.velocity is not None:
            raise ValueError("velocity: a wall's velocity comes from its motion")
        if (self.velocity_gradient is None) != (self.velocity_centre is None):
            raise ValueError("velocity_gradient: give it together with velocity_centre")
        if self.velocity_gradient is not None:
            if self.role != "fluid" or not self.lattice:
                raise ValueError("velocity_gradient: only a lattice fluid body has one")
            if len(self.velocity_gradient) != dim or any(len(r) != dim
                                                         for r in self.velocity_gradient):
                raise ValueError(f"velocity_gradient: needs {dim} rows of {dim} components "
                                 f"when dim = {dim}")
            if len(self.velocity_centre) != dim:
                raise ValueError(f"velocity_centre: needs {dim} coordinates when dim = {dim}")

    def initial_velocity(self, points: np.ndarray) -> np.ndarray | None:
        """Initial velocity [m/s] of the particles at ``points`` (M, d): ``velocity`` plus the
        linear field G (x - centre); None when the body gives neither."""
        if self.velocity is None and self.velocity_gradient is None:
            return None
        out = np.zeros_like(points, dtype=np.float64)
        if self.velocity is not None:
            out += np.asarray(self.velocity, float)
        if self.velocity_gradient is not None:
            G = np.asarray(self.velocity_gradient, float)
            out += (points - np.asarray(self.velocity_centre, float)) @ G.T
        return out

    def bounds(self, dim: int) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box (lo, hi) around the shape [m]."""
        raise NotImplementedError

    def contains(self, points: np.ndarray, tol: float) -> np.ndarray:
        """Boolean mask of the points (M, d) inside the shape or within ``tol`` of it."""
        raise NotImplementedError


class Box(_Body):
    """Axis-aligned rectangle (2D) or box (3D) from ``lower`` to ``upper``."""

    shape: Literal["box"] = "box"
    lower: Vector
    upper: Vector

    def vectors(self):
        return {"lower": self.lower, "upper": self.upper}

    def check_dimension(self, dim: int) -> None:
        super().check_dimension(dim)
        if any(u <= lo for lo, u in zip(self.lower, self.upper)):
            raise ValueError("upper: must exceed lower in every coordinate")

    def bounds(self, dim):
        return np.asarray(self.lower, float), np.asarray(self.upper, float)

    def contains(self, points, tol):
        lo, hi = self.bounds(points.shape[1])
        return np.all((points >= lo - tol) & (points <= hi + tol), axis=1)


class Ball(_Body):
    """Circle (2D) or sphere (3D) of ``radius`` about ``centre``."""

    shape: Literal["circle", "sphere"] = "circle"
    centre: Vector
    radius: Length

    def vectors(self):
        return {"centre": self.centre}

    def check_dimension(self, dim: int) -> None:
        super().check_dimension(dim)
        if (self.shape == "sphere") != (dim == 3):
            raise ValueError(f"shape: {self.shape!r} needs dim = {2 if dim == 3 else 3}; "
                             f"use {'sphere' if dim == 3 else 'circle'}")

    def bounds(self, dim):
        c = np.asarray(self.centre, float)
        return c - self.radius, c + self.radius

    def contains(self, points, tol):
        c = np.asarray(self.centre, float)
        return np.sum((points - c) ** 2, axis=1) <= (self.radius + tol) ** 2


class Cylinder(_Body):
    """Solid cylinder of ``radius`` around the segment ``start`` .. ``end`` (3D)."""

    shape: Literal["cylinder"] = "cylinder"
    start: Vector
    end: Vector
    radius: Length

    def vectors(self):
        return {"start": self.start, "end": self.end}

    def check_dimension(self, dim: int) -> None:
        super().check_dimension(dim)
        if dim != 3:
            raise ValueError("shape: 'cylinder' needs dim = 3 (use 'circle' in 2D)")
        if np.allclose(self.start, self.end):
            raise ValueError("end: must differ from start")

    def bounds(self, dim):
        a, b = np.asarray(self.start, float), np.asarray(self.end, float)
        return np.minimum(a, b) - self.radius, np.maximum(a, b) + self.radius

    def contains(self, points, tol):
        a, b = np.asarray(self.start, float), np.asarray(self.end, float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        axis /= length
        rel = points - a
        along = rel @ axis
        radial2 = np.sum(rel * rel, axis=1) - along * along
        return ((along >= -tol) & (along <= length + tol)
                & (radial2 <= (self.radius + tol) ** 2))


class _Extruded(_Body):
    """A closed polygon in the (x, vertical) plane; in 3D extruded along y over ``span``."""

    span: Optional[Annotated[list[Coordinate], Field(min_length=2, max_length=2)]] = Field(
        None, description="3D only: [y_min, y_max] of the extrusion [m]")

    def polygon(self) -> np.ndarray:
        raise NotImplementedError

    def check_dimension(self, dim: int) -> None:
        super().check_dimension(dim)
        if dim == 3 and self.span is None:
            raise ValueError("span: a polygon needs [y_min, y_max] when dim = 3")
        if dim == 2 and self.span is not None:
            raise ValueError("span: is used only when dim = 3")
        if self.span is not None and self.span[1] <= self.span[0]:
            raise ValueError("span: y_max must exceed y_min")

    def bounds(self, dim):
        v = self.polygon()
        lo, hi = v.min(axis=0), v.max(axis=0)
        if dim == 2:
            return lo, hi
        return (np.array([lo[0], self.span[0], lo[1]]), np.array([hi[0], self.span[1], hi[1]]))

    def contains(self, points, tol):
        from .meshes import polygon_contains

        if points.shape[1] == 2:
            return polygon_contains(self.polygon(), np.ascontiguousarray(points), tol)
        y = points[:, 1]
        inside = (y >= self.span[0] - tol) & (y <= self.span[1] + tol)
        out = np.zeros(points.shape[0], dtype=bool)
        if inside.any():
            plane = np.ascontiguousarray(points[inside][:, [0, 2]])
            out[inside] = polygon_contains(self.polygon(), plane, tol)
        return out


class Polygon(_Extruded):
    """A polygon given by its vertices [[x, vertical], ...] (closed automatically)."""

    shape: Literal["polygon"] = "polygon"
    vertices: Annotated[list[Annotated[list[Coordinate], Field(min_length=2, max_length=2)]],
                        Field(min_length=3)]

    def polygon(self):
        return np.asarray(self.vertices, dtype=float)


class PolylineFile(_Extruded):
    """A closed polyline read from a two-column text or CSV file (x, vertical)."""

    shape: Literal["polyline"] = "polyline"
    file: str


    def polygon(self):
        from .meshes import read_polyline

        cached = getattr(self, "_vertices", None)
        if cached is None:
            cached = read_polyline(self.file)
            object.__setattr__(self, "_vertices", cached)
        return cached


class StlSurface(_Body):
    """A closed triangulated surface from an STL file (3D), scaled then translated."""

    shape: Literal["stl"] = "stl"
    file: str
    scale: Length = 1.0
    translate: Optional[Vector] = None


    def vectors(self):
        return {"translate": self.translate}

    def check_dimension(self, dim: int) -> None:
        super().check_dimension(dim)
        if dim != 3:
            raise ValueError("shape: 'stl' needs dim = 3 (use 'polyline' in 2D)")

    def triangles(self) -> np.ndarray:
        from .meshes import read_stl

        cached = getattr(self, "_triangles", None)
        if cached is None:
            cached = read_stl(self.file) * self.scale
            if self.translate is not None:
                cached = cached + np.asarray(self.translate, float)
            object.__setattr__(self, "_triangles", np.ascontiguousarray(cached))
        return cached

    def bounds(self, dim):
        t = self.triangles().reshape(-1, 3)
        return t.min(axis=0), t.max(axis=0)

    def contains(self, points, tol):
        from .meshes import surface_contains

        return surface_contains(self.triangles(), np.ascontiguousarray(points), tol)


class OpenTank(_Body):
    """The open tank of the textbook code mps.c (Koshizuka et al. 2014; mps-notes 1.11).

    Interior lattice sites ``origin + i l0`` for i = 1 .. size/l0 along each horizontal axis
    and upwards from the first row above the floor; the first wall layers sit at ``origin``
    (x = 0 and the floor by default). Walls stand up to ``size[-1]``; the top is open. Layers
    are counted by chessboard distance from the interior; the top ``wall_layers`` rows of every
    layer are WALL, as in mps.c. Always a wall with its layers outside the interior.
    """

    shape: Literal["open-tank"] = "open-tank"
    role: Literal["wall"] = "wall"
    side: Literal["outside"] = "outside"
    size: Annotated[list[Length], Field(min_length=2, max_length=3)]
    origin: Optional[Vector] = None

    def vectors(self):
        return {"size": self.size, "origin": self.origin}

    def origin_array(self, dim: int) -> np.ndarray:
        return np.zeros(dim) if self.origin is None else np.asarray(self.origin, float)

    def bounds(self, dim):
        o = self.origin_array(dim)
        return o, o + np.asarray(self.size, float)

    def cells(self, l0: float) -> np.ndarray:
        """Interior sites along each axis (tolerant to round-off such as 0.25/0.025)."""
        return np.floor(np.asarray(self.size, float) / l0 + 1e-6).astype(np.int64)

    def origin_index(self, l0: float) -> np.ndarray:
        o = self.origin_array(len(self.size)) / l0
        index = np.rint(o)
        if np.any(np.abs(o - index) > 1e-6):
            raise ValueError(f"origin: {self.origin} is not on the l0 = {l0} lattice")
        return index.astype(np.int64)


class ParticleFile(_Body):
    """Particles read from a file (MPS-Basic .prof, CSV, VTU or an mpsflow frames.h5 with
    ``step``), taken as they are. Their kinds come from the file unless ``role`` is given:
    ``fluid`` makes every particle fluid, ``wall`` every fluid particle of the file a wall."""

    shape: Literal["particles"] = "particles"
    role: Optional[Literal["fluid", "wall"]] = None
    file: str
    step: Optional[Annotated[int, Field(ge=0)]] = None

    lattice: ClassVar[bool] = False


Body = Annotated[Union[Box, Ball, Cylinder, Polygon, PolylineFile, StlSurface, OpenTank,
                       ParticleFile], Field(discriminator="shape")]
SHAPE_NAMES = ("box", "circle", "sphere", "cylinder", "polygon", "polyline", "stl",
               "open-tank", "particles")


def body_lattice_range(body: _Body, dim: int, l0: float, layers: int, tol: float):
    """Index range (lo, hi), inclusive, of the lattice sites a lattice body can touch."""
    lo, hi = body.bounds(dim)
    lo_i = np.ceil((lo - tol) / l0).astype(np.int64)
    hi_i = np.floor((hi + tol) / l0).astype(np.int64)
    if body.role == "wall" and body.side == "outside":
        lo_i -= layers + 1
        hi_i += layers + 1
    return lo_i, hi_i


def fluid_extent(bodies: dict[str, _Body], dim: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Box around every lattice fluid body [m], or None when there is none."""
    boxes = [b.bounds(dim) for b in bodies.values() if b.lattice and b.role == "fluid"]
    if not boxes:
        return None
    return (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0))
