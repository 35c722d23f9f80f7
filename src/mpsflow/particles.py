"""Particle state as a structure of arrays.

Every field is a contiguous NumPy array indexed by particle; the compiled kernels take these
arrays directly. ``ids`` holds each particle's original index: outputs are written in that order, so they stay
comparable if a later version reorders particles in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FLUID = 0
WALL = 1  # in the PPE, never moved
DUMMY = 2  # completes the number density of walls only

# Every per-particle array of Particles, in field order (copies, reorderings, MPI transfers).
FIELDS = ("position", "velocity", "kind", "ids", "pressure", "pressure_raw", "number_density",
          "surface", "body")


@dataclass
class Particles:
    position: np.ndarray  # (N, d)
    velocity: np.ndarray  # (N, d)
    kind: np.ndarray  # (N,) int8: FLUID, WALL, DUMMY
    ids: np.ndarray = field(default=None)  # (N,) int64 original index
    pressure: np.ndarray = field(default=None)  # pressure used by the gradient [Pa]
    pressure_raw: np.ndarray = field(default=None)  # PPE solution before any clamping [Pa]
    number_density: np.ndarray = field(default=None)  # n* of the last step
    surface: np.ndarray = field(default=None)  # (N,) int8: 1 = Dirichlet free surface
    body: np.ndarray = field(default=None)  # (N,) int16: index of the body it came from

    def __post_init__(self) -> None:
        self.position = np.ascontiguousarray(self.position, dtype=np.float64)
        self.velocity = np.ascontiguousarray(self.velocity, dtype=np.float64)
        self.kind = np.ascontiguousarray(self.kind, dtype=np.int8)
        n = self.position.shape[0]
        if self.ids is None:
            self.ids = np.arange(n, dtype=np.int64)
        for name, dtype in (("pressure", np.float64), ("pressure_raw", np.float64),
                            ("number_density", np.float64), ("surface", np.int8),
                            ("body", np.int16)):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(n, dtype=dtype))

    @property
    def n(self) -> int:
        return self.position.shape[0]

    @property
    def dim(self) -> int:
        return self.position.shape[1]

    def count(self, kind: int) -> int:
        return int(np.count_nonzero(self.kind == kind))

    def copy(self) -> "Particles":
        return Particles(**{k: getattr(self, k).copy() for k in FIELDS})
