"""Compile every kernel launch of a simulator run for a real GPU (PTX for compute capability
8.0), from the argument types that tests/gpu/gpu_checks.py recorded. The simulator runs the
kernels as Python and never types or lowers them; this does, without a GPU.

Run as ``python tests/gpu/ptx_check.py LAUNCHES.json`` (without NUMBA_ENABLE_CUDASIM); prints a
JSON object: the signatures compiled and the failures, one line each. Needs NVVM, which
``numba-cuda[cu12]`` installs (nvidia-cuda-nvcc-cu12); exit 3 if it cannot be found.
"""

from __future__ import annotations

import json
import sys
import types as pytypes

import numpy as np


def main() -> None:
    import numba
    import numba.cuda.dispatcher as dispatcher
    from numba import cuda, types

    # Device functions compile for the current device's compute capability; there is none, so
    # name one (the kernels' own compile gets cc below).
    dispatcher.get_current_device = lambda: pytypes.SimpleNamespace(compute_capability=(8, 0))
    from mpsflow.gpu import kernels

    try:
        from numba.cuda.cudadrv import nvvm

        nvvm.NVVM()
    except Exception as err:  # no libnvvm: not a result
        print(json.dumps({"error": f"NVVM not found: {err}"}))
        sys.exit(3)

    def rebuild(word):
        if word[0] == "array":
            return types.Array(numba.from_dtype(np.dtype(word[1])), word[2], "C")
        return {"bool": types.boolean, "int64": types.int64, "float64": types.float64}[word[0]]

    launches = json.loads(open(sys.argv[1]).read())
    compiled, failures = 0, []
    for name, words in launches:
        kernel = getattr(kernels, name)
        signature = tuple(rebuild(w) for w in words)
        try:
            cuda.compile_ptx(kernel.py_func, signature, cc=(8, 0))
            compiled += 1
        except Exception as err:
            failures.append(f"{name}{signature}: {type(err).__name__}: "
                            f"{str(err).splitlines()[0] if str(err) else ''}")
    print(json.dumps({"compiled": compiled, "failures": failures}))


if __name__ == "__main__":
    main()
