"""The GPU backend: the whole MPS step on one NVIDIA GPU, with numba-cuda kernels.

Chosen with ``device = "gpu"`` in a case file or ``mpsflow run CASE --device gpu``. The particle
state stays on the device between steps (:class:`mpsflow.gpu.stepper.GpuStepper`); the kernels
are in :mod:`mpsflow.gpu.kernels`. Without a GPU, numba's CUDA simulator
(``NUMBA_ENABLE_CUDASIM=1``) runs the same kernels on the CPU, slowly: the tests use it.

This module imports nothing from numba.cuda until a GPU run starts, so that a CPU run never
pays for it. It says which strategies the GPU step has (:func:`unsupported`).
"""

from __future__ import annotations

from ..errors import CaseError

# The strategies of the case file that the GPU step implements; the others are CPU-only.
SOURCES = ("standard", "tanaka-masunaga")
SURFACE_DETECTORS = ("number-density", "neighbour-count", "combined")
GRADIENTS = ("standard", "minimum-pressure", "symmetric", "corrected", "corrected-difference")


def unsupported(case) -> str | None:
    """The first option of ``case`` that only the CPU step has, as a sentence; None if the
    GPU step runs the whole case."""
    s = case.scheme
    checks = [
        (s.source_term in SOURCES, f"scheme.source_term = {s.source_term!r}",
         ", ".join(SOURCES)),
        (s.surface_detection in SURFACE_DETECTORS,
         f"scheme.surface_detection = {s.surface_detection!r}", ", ".join(SURFACE_DETECTORS)),
        (s.gradient in GRADIENTS, f"scheme.gradient = {s.gradient!r}", ", ".join(GRADIENTS)),
        (s.laplacian == "standard", f"scheme.laplacian = {s.laplacian!r}", "standard"),
        (s.divergence == "standard", f"scheme.divergence = {s.divergence!r}", "standard"),
        (s.wall_pressure == "solved", f"scheme.wall_pressure = {s.wall_pressure!r}", "solved"),
        (s.velocity_filter == 0.0, f"scheme.velocity_filter = {s.velocity_filter:g}", "0"),
        (s.shifting == 0.0, f"scheme.shifting = {s.shifting:g}", "0"),
    ]
    for ok, what, offered in checks:
        if not ok:
            return f"{what} is CPU-only (the GPU step has: {offered})"
    return None


def simulated() -> bool:
    """True when numba runs CUDA kernels in its simulator (NUMBA_ENABLE_CUDASIM=1)."""
    from numba import config

    return bool(getattr(config, "ENABLE_CUDASIM", 0))


def why_no_gpu() -> str | None:
    """None when a CUDA device (or numba's CUDA simulator) can run the kernels; otherwise why
    not, in a few words."""
    try:
        from numba import cuda
    except Exception as err:  # numba-cuda missing or broken
        return f"numba's CUDA target cannot be imported ({err}); pip install 'mpsflow[gpu]'"
    try:
        if cuda.is_available():
            return None
    except Exception as err:  # a driver that fails to load
        return f"the CUDA driver failed to load ({err})"
    return ("no CUDA GPU found (numba.cuda sees no driver or device); on a machine with an "
            "NVIDIA GPU: pip install 'mpsflow[gpu]'")


def require_gpu(case) -> None:
    """Raise a one-line :class:`CaseError` unless ``case`` can run on the GPU here."""
    reason = unsupported(case)
    if reason is not None:
        raise CaseError(f"device = 'gpu': {reason}; run it with device = 'cpu'")
    reason = why_no_gpu()
    if reason is not None:
        raise CaseError(f"device = 'gpu': {reason}")
