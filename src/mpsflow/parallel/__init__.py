"""Runs over several MPI processes: slab domain decomposition, ghost (halo) particles, and the
distributed pressure solve (issue 17).

``mpiexec -n N mpsflow run CASE`` (or ``mpirun``) starts N copies of the same command; each
detects the launch here, and :class:`~mpsflow.simulation.Simulation` then drives a
:class:`~mpsflow.parallel.stepper.DistributedStepper` instead of the one-process stepper.
A run that was not started by an MPI launcher never imports mpi4py (importing it initialises
MPI, which costs time and prints warnings on machines without a network).
"""

from __future__ import annotations

import os

# Environment variables an MPI launcher sets in every process it starts, with the world size:
# MPICH's Hydra (PMI_SIZE), Open MPI (OMPI_COMM_WORLD_SIZE), Intel MPI / Slurm's PMI-2
# (PMI_SIZE), PMIx launchers (PMIX_SIZE is not always set; OMPI's is), Slurm's srun
# (SLURM_NTASKS together with PMI_RANK or PMIX_RANK).
_SIZE_VARIABLES = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MPI_LOCALNRANKS")


def launched_size() -> int:
    """The world size the MPI launcher announced in the environment, 1 if none did."""
    for name in _SIZE_VARIABLES:
        value = os.environ.get(name)
        if value and value.isdigit():
            return int(value)
    if os.environ.get("SLURM_NTASKS", "").isdigit() and (
            "PMI_RANK" in os.environ or "PMIX_RANK" in os.environ):
        return int(os.environ["SLURM_NTASKS"])
    return 1


_WORLD = None


def world():
    """mpi4py's COMM_WORLD when this process is one of several MPI ranks, else None.

    MPSFLOW_MPI=0 forces the one-process path even under a launcher."""
    global _WORLD
    if _WORLD is not None:
        return _WORLD
    if os.environ.get("MPSFLOW_MPI", "1") == "0" or launched_size() < 2:
        return None
    try:
        from mpi4py import MPI
    except ImportError:
        from ..errors import CaseError

        raise CaseError("started by an MPI launcher, but mpi4py is not installed: "
                        "pip install \"mpsflow[mpi]\"") from None
    comm = MPI.COMM_WORLD
    if comm.Get_size() < 2:
        return None
    _WORLD = comm
    return comm


def rank() -> int:
    """This process's rank (0 outside MPI)."""
    comm = world()
    return 0 if comm is None else comm.Get_rank()


def is_root() -> bool:
    return rank() == 0


def launcher_options(launcher: str) -> list[str]:
    """Options a launcher needs to start the tests and benchmarks here: Open MPI's mpirun
    refuses to run as root and to place more ranks than cores unless told (MPICH's Hydra
    needs neither)."""
    import subprocess

    try:
        version = subprocess.run([launcher, "--version"], capture_output=True, text=True,
                                 timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    if "Open MPI" not in version and "OpenRTE" not in version:
        return []
    return (["--allow-run-as-root"] if os.geteuid() == 0 else []) + ["--oversubscribe"]


def find_launcher(python: str, given: str | None = None) -> str | None:
    """The MPI launcher for the benchmarks: ``given``, else the ``mpiexec`` beside the
    interpreter ``python`` (the venv's MPICH wheel), else the one on PATH; None if none."""
    import shutil
    from pathlib import Path

    if given:
        return given
    beside = Path(python).parent / "mpiexec"
    return str(beside) if beside.is_file() else shutil.which("mpiexec")
