"""A newcomer's first hour: wall time of `mpsflow run dam-break` with an empty Numba cache,
then warm, and the import time of the command line.

    python benchmarks/startup_first_run.py [SRC] [--skip-cold] [--repeat 3]

SRC is a source tree (default: this checkout's src). It is copied to a scratch folder and run
from there with PYTHONPATH, so emptying its Numba cache (the *.nbi/*.nbc files that Numba
writes to __pycache__ beside each module of a package installed from source) does not touch
the cache of the checkout others are working in. Run it under
`flock /tmp/mpsflow-timing.lock` on a shared machine. Timings are measurements, never test
assertions.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _clear_cache(src: Path) -> int:
    gone = 0
    for pattern in ("*.nbi", "*.nbc"):
        for f in src.rglob(pattern):
            f.unlink()
            gone += 1
    return gone


def _timed(cmd: list[str], env: dict) -> float:
    """Wall seconds of one run; its CPU seconds (user + system) are printed too, since on a
    shared machine the wall time also counts the other processes."""
    cpu0 = os.times()
    t = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    took = time.perf_counter() - t
    cpu1 = os.times()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    cpu = (cpu1.children_user - cpu0.children_user) + (cpu1.children_system
                                                         - cpu0.children_system)
    print(f"  {took:.2f} s wall, {cpu:.2f} s CPU: {' '.join(cmd[1:4])}", flush=True)
    return took


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("src", nargs="?", default=str(Path(__file__).resolve().parents[1] / "src"))
    ap.add_argument("--skip-cold", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--case", default="dam-break")
    args = ap.parse_args()
    scratch = Path(tempfile.mkdtemp(prefix="mpsflow-startup-"))
    src = scratch / "src"
    shutil.copytree(args.src, src, ignore=shutil.ignore_patterns("*.nbi", "*.nbc"))
    env = dict(os.environ, PYTHONPATH=str(src))
    env.pop("NUMBA_CACHE_DIR", None)
    out = scratch / "run"
    run = [sys.executable, "-m", "mpsflow.cli", "run", args.case, "--out", str(out), "-q", "-f"]
    if not args.skip_cold:
        _clear_cache(src)
        print(f"empty cache, first run: {_timed(run, env):.2f} s", flush=True)
    else:
        _timed(run, env)
    warm = [_timed(run, env) for _ in range(args.repeat)]
    print(f"warm run (figures included): min {min(warm):.2f} s, all "
          + ", ".join(f"{w:.2f}" for w in warm), flush=True)
    imp = [_timed([sys.executable, "-c", "import mpsflow.cli"], env) for _ in range(args.repeat)]
    print(f"python -c 'import mpsflow.cli': min {min(imp):.2f} s", flush=True)
    shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
