"""Output writers: particle frames (VTU + a ParaView .pvd series, one HDF5 file), the per-step
diagnostics CSV and the run summary.

Writers follow one small protocol: ``open(sim)`` once, ``frame(sim)`` at every output time and
``close(sim)`` at the end. Fields are written in the particles' original order.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from xml.sax.saxutils import quoteattr

import h5py
import meshio
import numpy as np

from .diagnostics import COLUMNS
from .particles import Particles

FRAME_FIELDS = ("velocity", "pressure_raw", "pressure", "number_density", "surface", "kind")


def frame_fields(p: Particles) -> dict[str, np.ndarray]:
    order = np.argsort(p.ids)
    return {"position": p.position[order], "velocity": p.velocity[order],
            "pressure_raw": p.pressure_raw[order], "pressure": p.pressure[order],
            "number_density": p.number_density[order], "surface": p.surface[order],
            "kind": p.kind[order], "id": p.ids[order]}


class VTUWriter:
    """One VTU file per frame under ``frames/`` and ``frames.pvd`` listing them with times."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.entries: list[tuple[float, str]] = []

    def open(self, sim) -> None:
        (self.directory / "frames").mkdir(parents=True, exist_ok=True)

    def frame(self, sim) -> None:
        f = frame_fields(sim.particles)
        pos = f["position"]
        points = np.zeros((pos.shape[0], 3))
        points[:, : pos.shape[1]] = pos
        vel = np.zeros((pos.shape[0], 3))
        vel[:, : pos.shape[1]] = f["velocity"]
        name = f"frames/frame_{sim.step_index:07d}.vtu"
        mesh = meshio.Mesh(
            points, [("vertex", np.arange(pos.shape[0]).reshape(-1, 1))],
            point_data={"velocity": vel, "pressure_raw": f["pressure_raw"],
                        "pressure": f["pressure"], "number_density": f["number_density"],
                        "surface": f["surface"].astype(np.int32),
                        "kind": f["kind"].astype(np.int32), "id": f["id"].astype(np.int64)})
        tmp = self.directory / (name + ".tmp.vtu")
        meshio.write(tmp, mesh, file_format="vtu", binary=True)
        tmp.replace(self.directory / name)
        self.entries.append((sim.time, name))
        self._write_pvd()

    def _write_pvd(self) -> None:
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
                 "  <Collection>"]
        for t, name in self.entries:
            lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(name)}/>')
        lines += ["  </Collection>", "</VTKFile>", ""]
        tmp = self.directory / "frames.pvd.tmp"
        tmp.write_text("\n".join(lines))
        tmp.replace(self.directory / "frames.pvd")

    def close(self, sim) -> None:
        pass


class HDF5Writer:
    """All frames in ``frames.h5``: datasets of shape (n_frames, N, ...) plus time and step."""

    def __init__(self, directory: Path):
        self.path = Path(directory) / "frames.h5"
        self.file: h5py.File | None = None

    def open(self, sim) -> None:
        p = sim.particles
        n, d = p.position.shape
        self.file = h5py.File(self.path, "w")
        f = self.file
        f.attrs["case"] = sim.case.to_toml()
        f.attrs["dim"] = d
        f.attrs["spacing"] = sim.case.particles.spacing
        f.create_dataset("kind", data=frame_fields(p)["kind"])
        f.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8")
        f.create_dataset("step", shape=(0,), maxshape=(None,), dtype="i8")
        chunk = min(n, 65536)
        for name, shape, dtype in (("position", (n, d), "f8"), ("velocity", (n, d), "f8"),
                                   ("pressure_raw", (n,), "f8"), ("pressure", (n,), "f8"),
                                   ("number_density", (n,), "f8"), ("surface", (n,), "i1")):
            f.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                             chunks=(1, chunk, *shape[1:]), compression="gzip",
                             compression_opts=1)

    def frame(self, sim) -> None:
        f = self.file
        fields = frame_fields(sim.particles)
        k = f["time"].shape[0]
        f["time"].resize((k + 1,))
        f["time"][k] = sim.time
        f["step"].resize((k + 1,))
        f["step"][k] = sim.step_index
        for name in ("position", "velocity", "pressure_raw", "pressure", "number_density",
                     "surface"):
            ds = f[name]
            ds.resize((k + 1, *ds.shape[1:]))
            ds[k] = fields[name]
        f.flush()

    def close(self, sim) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None


class DiagnosticsWriter:
    """``diagnostics.csv``: one row per step (and the initial state as step 0)."""

    def __init__(self, directory: Path, flush_every: int = 200):
        self.path = Path(directory) / "diagnostics.csv"
        self.flush_every = flush_every
        self._handle = None
        self._writer = None
        self._pending = 0

    def open(self, sim) -> None:
        self._handle = open(self.path, "w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerow(COLUMNS)

    def row(self, values: tuple) -> None:
        self._writer.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in values])
        self._pending += 1
        if self._pending >= self.flush_every:
            self._handle.flush()
            self._pending = 0

    def close(self, sim) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


def read_diagnostics(directory: Path) -> dict[str, np.ndarray]:
    path = Path(directory) / "diagnostics.csv"
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names}


def write_json(path: Path, data: dict) -> None:
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)
