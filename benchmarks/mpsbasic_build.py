"""Build MPS-Basic (https://github.com/MPS-Basic/MPS-Basic) for `mpsflow bench --compare-mpsbasic`.

    python benchmarks/mpsbasic_build.py SOURCE --out BINARY [--include DIR ...]

SOURCE is a checkout of MPS-Basic; this project holds none of its code. The solver is compiled
with g++ -O2 -DNDEBUG, C++17, without OpenMP (one thread), from every src/**/*.cpp, which are
the sources of its CMakeLists.txt target `mps`. Its CMake build fetches its dependencies from
the network; this one uses installed headers instead:

    apt-get install -y g++ libeigen3-dev libyaml-cpp-dev libfccp-dev

and argparse (p-ranav/argparse v3.0, header only, not packaged in Debian 12): pass the
directory holding argparse/argparse.hpp with --include (or MPSBASIC_INCLUDE).
"""

import argparse
import shlex
import sys
from pathlib import Path

from mpsflow.errors import CaseError
from mpsflow.studies.bench import build_mpsbasic, mpsbasic_build_command

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="MPS-Basic checkout")
    parser.add_argument("--out", "-o", type=Path, required=True, help="executable to write")
    parser.add_argument("--include", "-I", action="append", default=[], metavar="DIR",
                        help="extra include directory (e.g. argparse's include/)")
    args = parser.parse_args()
    print(shlex.join(mpsbasic_build_command(args.source, args.out, args.include)))
    try:
        print(build_mpsbasic(args.source, args.out, args.include))
    except CaseError as err:
        print(f"mpsbasic_build: error: {err}", file=sys.stderr)
        sys.exit(2)
