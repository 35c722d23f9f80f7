"""Output writers: particle frames (VTU + a ParaView .pvd series, one HDF5 file), the per-step
diagnostics CSV and the run summary.

Writers follow one small protocol: ``open(sim)`` once, ``frame(sim)`` at every output time and
``close(sim)`` at the end. Fields are written in the particles' original order.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import h5py
import numpy as np

from .particles import Particles

@contextlib.contextmanager
def atomic_target(path: Path, suffix: str = ".tmp"):
    """Yield a temporary name beside ``path``; rename it over ``path`` when the block completes,
    delete it when the block fails (a full disk must not leave a torn or empty file behind)."""
    path = Path(path)
    tmp = path.with_name(path.name + suffix)
    try:
        yield tmp
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise
    os.replace(tmp, path)


# Small frames are written uncompressed. Measured here at the README's dam break (584
# particles, 51 frames): zlib took 1.9 of the 2.9 ms of a VTU frame and saved 64 kB of it;
# gzip made each small HDF5 dataset chunked and took 2.5 of 3.8 ms a frame, for 12 kB
# (`benchmarks/frame_writing.py`). Large frames, where the bytes matter, keep compression.
COMPRESS_FRAME_BYTES = 1 << 20  # a VTU frame's raw point data from which it is zlib-compressed
COMPRESS_DATASET_BYTES = 1 << 16  # an HDF5 frame dataset from which it is gzip-compressed

FRAME_FIELDS = ("velocity", "pressure_raw", "pressure", "number_density", "surface", "kind")


def frame_fields(p: Particles) -> dict[str, np.ndarray]:
    order = np.argsort(p.ids)
    return {"position": p.position[order], "velocity": p.velocity[order],
            "pressure_raw": p.pressure_raw[order], "pressure": p.pressure[order],
            "number_density": p.number_density[order], "surface": p.surface[order],
            "kind": p.kind[order], "id": p.ids[order]}


# The point data of a VTU frame: name -> (numpy dtype written, components). Positions and
# velocities are padded to 3 components (ParaView's points are 3D).
VTU_POINT_DATA = {"velocity": (np.float64, 3), "pressure_raw": (np.float64, 1),
                  "pressure": (np.float64, 1), "number_density": (np.float64, 1),
                  "surface": (np.int32, 1), "kind": (np.int32, 1), "id": (np.int64, 1)}
_VTK_TYPES = {np.dtype(np.float64): "Float64", np.dtype(np.int32): "Int32",
              np.dtype(np.int64): "Int64"}


def write_vtu(path: Path, fields: dict[str, np.ndarray]) -> None:
    """One VTU file of the particles in ``fields`` (the arrays of :func:`frame_fields`), as
    vertices, written atomically."""
    import meshio  # here: 0.1 s of start-up that runs without VTU output need not pay

    pos = fields["position"]
    points = np.zeros((pos.shape[0], 3))
    points[:, : pos.shape[1]] = pos
    data = {}
    for name, (dtype, components) in VTU_POINT_DATA.items():
        if components == 3:
            padded = np.zeros((pos.shape[0], 3))
            padded[:, : pos.shape[1]] = fields[name]
            data[name] = padded
        else:
            data[name] = np.ascontiguousarray(fields[name], dtype=dtype)
    mesh = meshio.Mesh(points, [("vertex", np.arange(pos.shape[0]).reshape(-1, 1))],
                       point_data=data)
    raw_bytes = sum(a.nbytes for a in data.values()) + points.nbytes
    with atomic_target(path, ".tmp.vtu") as tmp:
        meshio.write(tmp, mesh, file_format="vtu", binary=True,
                     compression="zlib" if raw_bytes >= COMPRESS_FRAME_BYTES else None)


def write_pvtu(path: Path, pieces: list[str]) -> None:
    """The parallel index of one frame: a PUnstructuredGrid naming its pieces (paths relative
    to ``path``'s folder) and declaring the point data every piece holds (VTU_POINT_DATA)."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="PUnstructuredGrid" version="0.1" byte_order="LittleEndian">',
             '  <PUnstructuredGrid GhostLevel="0">', "    <PPointData>"]
    for name, (dtype, components) in VTU_POINT_DATA.items():
        lines.append(f'      <PDataArray type="{_VTK_TYPES[np.dtype(dtype)]}" '
                     f'Name="{name}" NumberOfComponents="{components}"/>')
    lines += ["    </PPointData>", "    <PPoints>",
              '      <PDataArray type="Float64" NumberOfComponents="3"/>', "    </PPoints>"]
    lines += [f"    <Piece Source={quoteattr(piece)}/>" for piece in pieces]
    lines += ["  </PUnstructuredGrid>", "</VTKFile>", ""]
    with atomic_target(path) as tmp:
        tmp.write_text("\n".join(lines))


def read_vtu_frame(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(points (N, 3), point data) of one frame, a one-process ``.vtu`` or the ``.pvtu`` index
    of MPI ranks' pieces (concatenated), in particle-id order either way."""
    import xml.etree.ElementTree as ET

    import meshio

    path = Path(path)
    if path.suffix != ".pvtu":
        mesh = meshio.read(path)
        return np.asarray(mesh.points), dict(mesh.point_data)
    meshes = [meshio.read(path.parent / piece.get("Source"))
              for piece in ET.parse(path).getroot().iter("Piece")]
    points = np.concatenate([np.asarray(m.points) for m in meshes])
    data = {name: np.concatenate([np.asarray(m.point_data[name]) for m in meshes])
            for name in meshes[0].point_data}
    order = np.argsort(data["id"], kind="stable")
    return points[order], {name: values[order] for name, values in data.items()}


class VTUWriter:
    """One VTU file per frame under ``frames/`` and ``frames.pvd`` listing them with times."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.entries: list[tuple[float, str]] = []

    def open(self, sim, resume_step: int | None = None) -> None:
        (self.directory / "frames").mkdir(parents=True, exist_ok=True)
        if resume_step is not None:
            from .checkpoint import vtu_frames

            self.entries = vtu_frames(self.directory, resume_step, sim.case.time.dt)
            self._write_pvd()

    def frame(self, sim) -> None:
        name = f"frames/frame_{sim.step_index:07d}.vtu"
        write_vtu(self.directory / name, frame_fields(sim.particles))
        self.entries.append((sim.time, name))
        self._write_pvd()

    def _write_pvd(self) -> None:
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
                 "  <Collection>"]
        for t, name in self.entries:
            lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(name)}/>')
        lines += ["  </Collection>", "</VTKFile>", ""]
        with atomic_target(self.directory / "frames.pvd") as tmp:
            tmp.write_text("\n".join(lines))

    def close(self, sim) -> None:
        pass


class PVTUWriter(VTUWriter):
    """Over MPI ranks: each rank writes its own particles of a frame, a piece
    ``frames/frame_<step>/rank_<r>.vtu``, and rank 0 writes the frame's index
    ``frames/frame_<step>.pvtu`` once every piece is on disk, then lists it in
    ``frames.pvd``. ParaView opens the series as one dataset; the ranks write in parallel."""

    reads_host = False  # the ranks write their own pieces: rank 0's whole set may be stale

    def __init__(self, directory: Path, stepper):
        super().__init__(directory)
        self.stepper = stepper

    def frame(self, sim) -> None:
        stem = f"frame_{sim.step_index:07d}"
        pieces = self.stepper.write_pieces(self.directory / "frames" / stem, sim.step_index)
        name = f"frames/{stem}.pvtu"
        write_pvtu(self.directory / name, [f"{stem}/{piece}" for piece in pieces])
        self.entries.append((sim.time, name))
        self._write_pvd()


class HDF5Writer:
    """All frames through one HDF5 file, ``frames.h5``, that survives a kill at any moment.

    Each frame is its own file ``frames/frame_NNNNNNN.h5``, written to a temporary name and
    renamed when complete. ``frames.h5`` is an index: the static fields (``kind``, attributes),
    the ``time`` and ``step`` of the frames, and virtual datasets of shape (n_frames, N, ...)
    mapping the frame files. Rebuilding it costs O(n_frames), so it is rewritten (under a
    temporary name, then renamed) after the first frame, at every checkpoint and at the end;
    after a kill it may lag behind the frame files, and :func:`rebuild_frames_index` (run by
    ``mpsflow plot`` and on resume) brings it up to date. A reader never finds a torn file.
    """

    FIELDS = (("position", "f8"), ("velocity", "f8"), ("pressure_raw", "f8"), ("pressure", "f8"),
              ("number_density", "f8"), ("surface", "i1"))

    def __init__(self, directory: Path, stepper=None):
        self.directory = Path(directory)
        self.path = self.directory / "frames.h5"
        self.frames: list[tuple[float, int, str]] = []
        self._static: dict | None = None
        # Over MPI ranks (a DistributedStepper): each rank writes its own particles of a
        # frame as a piece, and the frame file is a virtual dataset over the pieces.
        self.stepper = stepper

    @property
    def reads_host(self) -> bool:
        """Whether a frame reads rank 0's whole particle set (not when the ranks write
        pieces)."""
        return self.stepper is None or not self.stepper.pieces_ready()

    def open(self, sim, resume_step: int | None = None) -> None:
        (self.directory / "frames").mkdir(parents=True, exist_ok=True)
        p = sim.particles
        self._static = {"case": sim.case.to_toml(), "dim": p.position.shape[1],
                        "spacing": sim.case.particles.spacing,
                        "kind": frame_fields(p)["kind"], "n": p.n}
        if resume_step is not None:
            import re

            for path in sorted((self.directory / "frames").glob("frame_*.h5")):
                match = re.fullmatch(r"frame_(\d+)\.h5", path.name)
                if not match:
                    continue
                step = int(match.group(1))
                if step > resume_step:
                    path.unlink()
                    for piece in (path.parent / path.stem).glob("rank_*.h5"):
                        piece.unlink()  # (the ranks' pieces of a frame past the checkpoint)
                    continue
                with h5py.File(path, "r") as f:
                    self.frames.append((float(f.attrs["time"]), step, f"frames/{path.name}"))
            self._write_master()

    def frame(self, sim) -> None:
        stem = f"frame_{sim.step_index:07d}"
        name = f"frames/{stem}.h5"
        if self.stepper is not None and self.stepper.pieces_ready():
            pieces = self.stepper.write_h5_pieces(self.directory / "frames" / stem,
                                                  self.FIELDS)
            if pieces is not None:
                self._write_virtual_frame(sim, name, stem, pieces)
                return
            self.stepper.sync_host()  # the pieces would need too many mappings: gather
        fields = frame_fields(sim.particles)
        with atomic_target(self.directory / name) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["time"] = sim.time
            f.attrs["step"] = sim.step_index
            for field, dtype in self.FIELDS:
                data = fields[field].astype(dtype)
                f.create_dataset(field, data=data, **(
                    {"compression": "gzip", "compression_opts": 1}
                    if data.nbytes >= COMPRESS_DATASET_BYTES else {}))
        self.frames = [fr for fr in self.frames if fr[1] != sim.step_index]
        self.frames.append((sim.time, sim.step_index, name))
        if len(self.frames) == 1:
            self._write_master()

    def _write_virtual_frame(self, sim, name: str, stem: str, pieces) -> None:
        """The frame file as virtual datasets over the ranks' pieces ``stem/rank_RRRR.h5``:
        each piece holds its rank's particles in id order, and each run of consecutive ids
        (``runs``: piece row, first id, count) maps onto those rows of the frame."""
        n, d = sim.particles.n, sim.particles.position.shape[1]
        with atomic_target(self.directory / name) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["time"] = sim.time
            f.attrs["step"] = sim.step_index
            f.attrs["layout"] = f"virtual datasets over {stem}/rank_RRRR.h5"
            for field, dtype in self.FIELDS:
                shape = (n, d) if field in ("position", "velocity") else (n,)
                layout = h5py.VirtualLayout(shape=shape, dtype=dtype)
                for piece, runs in pieces:
                    rows = int(runs[:, 2].sum())
                    source = h5py.VirtualSource(f"{stem}/{piece}", field,
                                                shape=(rows, *shape[1:]))
                    for row, first, count in runs:
                        layout[first:first + count] = source[row:row + count]
                f.create_virtual_dataset(field, layout,
                                         fillvalue=np.nan if dtype == "f8" else 0)
        self.frames = [fr for fr in self.frames if fr[1] != sim.step_index]
        self.frames.append((sim.time, sim.step_index, name))
        if len(self.frames) == 1:
            self._write_master()

    def sync(self, sim=None) -> None:
        """Bring frames.h5 up to date with the frame files written so far."""
        if self._static is not None and self.frames:
            self._write_master()

    def _write_master(self) -> None:
        st = self._static
        n, d = st["n"], st["dim"]
        with atomic_target(self.path) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["case"] = st["case"]
            f.attrs["dim"] = d
            f.attrs["spacing"] = st["spacing"]
            f.attrs["layout"] = "virtual datasets over frames/frame_NNNNNNN.h5"
            f.create_dataset("kind", data=st["kind"])
            f.create_dataset("time", data=np.array([fr[0] for fr in self.frames], dtype="f8"))
            f.create_dataset("step", data=np.array([fr[1] for fr in self.frames], dtype="i8"))
            for field, dtype in self.FIELDS:
                shape = (n, d) if field in ("position", "velocity") else (n,)
                layout = h5py.VirtualLayout(shape=(len(self.frames), *shape), dtype=dtype)
                for k, (_, _, name) in enumerate(self.frames):
                    layout[k] = h5py.VirtualSource(name, field, shape=shape)
                f.create_virtual_dataset(field, layout, fillvalue=np.nan if dtype == "f8" else 0)

    def close(self, sim) -> None:
        self.sync()


def rebuild_frames_index(directory: Path) -> bool:
    """Rewrite ``frames.h5`` from the frame files in ``directory/frames`` (after a kill).
    Returns False when there is nothing to index."""
    import re

    directory = Path(directory)
    files = sorted(p for p in (directory / "frames").glob("frame_*.h5")
                   if re.fullmatch(r"frame_\d+\.h5", p.name))
    index = directory / "frames.h5"
    if not files or not index.is_file():
        return False
    with h5py.File(index, "r") as f:
        known = int(f["time"].shape[0])
        static = {"case": f.attrs["case"], "dim": int(f.attrs["dim"]),
                  "spacing": float(f.attrs["spacing"]), "kind": f["kind"][:]}
    if known == len(files):
        return True
    writer = HDF5Writer(directory)
    writer._static = {**static, "n": static["kind"].shape[0]}
    for path in files:
        with h5py.File(path, "r") as f:
            writer.frames.append((float(f.attrs["time"]), int(f.attrs["step"]),
                                  f"frames/{path.name}"))
    writer._write_master()
    return True


class StepCSV:
    """A CSV file with one row per step: created with its header, or, on resume, cut back to
    the checkpoint's step and appended to. Rows are flushed every ``flush_every`` writes."""

    def __init__(self, path: Path, header, flush_every: int = 200):
        self.path = Path(path)
        self.header = list(header)
        self.flush_every = flush_every
        self._handle = None
        self._writer = None
        self._pending = 0

    def open(self, sim=None, resume_step: int | None = None) -> None:
        if resume_step is not None:
            from .checkpoint import truncate_csv

            with open(self.path, newline="") as handle:
                found = next(csv.reader(handle), [])
            if found != self.header:  # appending would misalign the columns
                from .errors import CaseError

                raise CaseError(f"{self.path}: its columns are not this version's "
                                f"({len(found)} against {len(self.header)}); the run cannot "
                                "be resumed, rerun it from the start")
            truncate_csv(self.path, resume_step)
            self._handle = open(self.path, "a", newline="")
            self._writer = csv.writer(self._handle)
            return
        self._handle = open(self.path, "w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerow(self.header)

    def row(self, values) -> None:
        self._writer.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in values])
        self._pending += 1
        if self._pending >= self.flush_every:
            self._handle.flush()
            self._pending = 0

    def flush(self) -> None:
        if self._handle is not None:
            self._handle.flush()

    def close(self, sim=None) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


class DiagnosticsWriter(StepCSV):
    """``diagnostics.csv``: one row per step (and the initial state as step 0)."""

    def __init__(self, directory: Path, flush_every: int = 200):
        # Imported here: the figure process reads diagnostics.csv without the kernels.
        from .diagnostics import COLUMNS

        super().__init__(Path(directory) / "diagnostics.csv", COLUMNS, flush_every)


def read_diagnostics(directory: Path) -> dict[str, np.ndarray]:
    path = Path(directory) / "diagnostics.csv"
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names}


def write_json(path: Path, data: dict) -> None:
    with atomic_target(Path(path)) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
