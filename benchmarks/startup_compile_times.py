"""Which kernels does a plain run compile, and how long does each take? Runs a case in this
process with Numba's cache disabled for the process (nothing is read from or written to the
cache) and lists every compilation with its own time (nested compilations of callees
subtracted) and its signature.

    python benchmarks/startup_compile_times.py [CASE] [--set KEY=VALUE ...] [--top 40]

Use it to find kernels compiled for several signatures (int32 and int64, C and A layouts) or
both serial and parallel. Run under `flock /tmp/mpsflow-timing.lock` on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("case", nargs="?", default="dam-break")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--outputs", action="store_true", help="write outputs (no figures)")
    args = ap.parse_args()
    # An empty cache directory of our own: every kernel compiles, nothing is left behind where
    # others would read it.
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="mpsflow-nbcache-")
    t_import = time.process_time()
    import numba.core.event as ev

    from mpsflow.config import load_case, parse_assignment
    from mpsflow.simulation import Simulation
    t_import = time.process_time() - t_import

    overrides = dict(parse_assignment(s) for s in args.set)
    overrides.setdefault("output.figures", False)
    case = load_case(args.case, overrides)
    stack = []  # [name, start, child time]
    rows = []

    class Listener(ev.Listener):
        def on_start(self, event):
            stack.append([event.data["dispatcher"], event.data["args"], time.process_time(),
                          0.0])

        def on_end(self, event):
            disp, sig, start, child = stack.pop()
            total = time.process_time() - start
            if stack:
                stack[-1][3] += total
            name = f"{disp.py_func.__module__}.{disp.py_func.__qualname__}"
            if stack and not name.startswith("mpsflow"):  # a Numba internal: who needs it
                parent = stack[-1][0].py_func
                name += f" (for {parent.__module__}.{parent.__qualname__})"
            rows.append((total - child, total, name, str(sig),
                         bool(disp.targetoptions.get("parallel"))))

    ev.register("numba:compile", Listener())
    t = time.process_time()
    out = tempfile.mkdtemp(prefix="mpsflow-run-") if args.outputs else None
    Simulation(case, output_dir=out, force=True).run()
    wall = time.process_time() - t
    rows.sort(reverse=True)
    own = sum(r[0] for r in rows)
    print(f"imports {t_import:.2f} s; run {wall:.2f} s, of which compiling {own:.2f} s in "
          f"{len(rows)} compilations ({sum(r[4] for r in rows)} parallel)")
    names = {}
    for r in rows:
        names.setdefault(r[2], []).append(r)
    for name, rs in names.items():
        if len(rs) > 1:
            print(f"  {len(rs)} signatures: {name}")
    for own_s, total, name, sig, par in rows[: args.top]:
        print(f"{own_s:7.2f} {total:7.2f} {'P' if par else ' '} {name} {sig[:150]}")


if __name__ == "__main__":
    main()
