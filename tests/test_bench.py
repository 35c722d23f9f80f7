"""The benchmark harness produces its table; speed itself is measured, never asserted."""

import json
import os
import sys

import subprocess

import pytest

from mpsflow.studies.bench import (BASELINE_SHARE, case_overrides, compare_case,
                                   mpsbasic_settings, particle_bytes, run_bench, run_compare)


def test_bench_rows_and_table(tmp_path):
    rows = run_bench(tmp_path, ["0.05"], [1], warmup=1, steps=2)
    assert len(rows) == 1 and "error" not in rows[0], rows
    row = rows[0]
    assert row["fluid"] == 5 * 10  # a 0.25 x 0.5 column at l0 = 0.05
    assert row["ms_per_step"] > 0 and row["particle_steps_per_s"] > 0
    shares = [row[k] for k in ("share_neighbours", "share_ppe_assembly", "share_ppe_solve",
                               "share_rest")]
    assert abs(sum(shares) - 1.0) < 1e-9 and all(s >= 0 for s in shares[:3])
    assert json.loads((tmp_path / "bench.json").read_text())[0]["size"] == "0.05"
    table = (tmp_path / "bench.md").read_text()
    assert "| 0.05 | 2 | 1 | " in table
    # the row is its own baseline: no increment, so no bytes per particle
    assert row["baseline"]["size"] == "0.05" and row["bytes_per_particle"] is None
    assert f"| {row['peak_rss_mb']:.0f} | – |" in table
    assert "over baseline" in table


def test_bytes_per_particle_is_the_increment_over_the_baseline_where_it_is_large():
    base_mb, base_n = 200.0, 258
    # below the share of the baseline's peak the figure would be the interpreter's noise
    assert particle_bytes(base_mb * (1 + BASELINE_SHARE) - 1.0, 15_648, base_mb, base_n) is None
    assert particle_bytes(206.0, 584, base_mb, base_n) is None
    assert particle_bytes(base_mb, base_n, base_mb, base_n) is None
    big = particle_bytes(970.0, 1_030_112, base_mb, base_n)
    assert big == pytest.approx(770.0 * 2**20 / (1_030_112 - base_n))
    # a smaller process than the baseline never gives a figure
    assert particle_bytes(400.0, 100, base_mb, base_n) is None


def test_bench_runs_the_3d_dam_break(tmp_path):
    rows = run_bench(tmp_path, ["3d:0.05"], [1], warmup=1, steps=2)
    assert "error" not in rows[0], rows
    assert rows[0]["dim"] == 3 and rows[0]["fluid"] == 5 * 5 * 10  # 0.25 x 0.25 x 0.5 m


def test_million_case_has_a_million_fluid_particles():
    from mpsflow import load_case

    name, overrides = case_overrides("1m")
    case = load_case(name, overrides)
    l0 = case.particles.spacing
    fluid = round(case.column_width / l0) * round(case.column_height / l0)
    assert fluid == 1_000_000
    assert case.time.dt == 0.001 * l0 / 0.025


def test_3d_million_case_has_about_a_million_particles():
    from mpsflow import load_case
    from mpsflow.geometry import build_particles

    name, overrides = case_overrides("3d-1m")
    assert name == "dam-break-3d"
    fluid = build_particles(load_case(name, overrides)).count(0)
    assert fluid == 41 * 166 * 83  # lattice sites in 0.25 x 1.0 x 0.5 m at l0 = 0.006


def _settings(text):
    return dict(line.split(": ", 1) for line in text.splitlines())


def test_mpsbasic_settings_follow_the_mpsflow_case():
    from mpsflow import load_case
    from mpsflow.geometry import build_particles

    name, overrides = compare_case("0.00625")
    case = load_case(name, overrides)
    pos = build_particles(case).position
    yml = _settings(mpsbasic_settings(case, pos, "./input.prof", 0.01))
    assert float(yml["particleDistance"]) == 0.00625
    assert float(yml["dt"]) == case.time.dt == 0.001 * 0.00625 / 0.025
    for key in ("radiusRatioForNumberDensity", "radiusRatioForGradient",
                "radiusRatioForLaplacian"):
        assert float(yml[key]) == 2.1
    assert float(yml["relaxationCoefficientForPressure"]) == 0.2
    assert float(yml["compressibility"]) == case.scheme.compressibility == 0.45e-9
    assert yml["surfaceDetection-particleDistribution"] == "false"
    assert float(yml["outputPeriod"]) > float(yml["endTime"])  # no frame while timing
    lo = [float(v) for v in yml["domainMin"].strip("[]").split(",")]
    hi = [float(v) for v in yml["domainMax"].strip("[]").split(",")]
    assert all(lo[k] < pos[:, k].min() and pos[:, k].max() < hi[k] for k in range(2))
    assert lo[2] == hi[2] == 0.0  # 2D: z = 0


def _fake_mpsbasic(path, stop_after=None):
    """A stand-in executable that reads the settings as MPS-Basic does and prints its step
    lines on stderr (src/simulation.cpp: "%4d: t=%.3lfs")."""
    stop = "None" if stop_after is None else str(stop_after)
    path.write_text(f"""#!{sys.executable}
import sys
args = sys.argv
settings = dict(line.split(": ", 1) for line in open(args[args.index("--setting") + 1])
                .read().splitlines())
dt, end = float(settings["dt"]), float(settings["endTime"])
t, k = 0.0, 0
while t < end:
    k += 1
    t += dt
    if {stop} is not None and k > {stop}:
        print("Pressure calculation failed.", file=sys.stderr)
        sys.exit(255)
    print(f"{{k:4d}}: t={{t:.3f}}s", file=sys.stderr, flush=True)
""")
    path.chmod(0o755)
    return path


def test_compare_times_both_and_writes_the_side_by_side_table(tmp_path):
    fake = _fake_mpsbasic(tmp_path / "mps")
    rows = run_compare(tmp_path / "out", ["0.05"], fake, warmup=1, steps=3, repeat=2)
    row = rows[0]
    assert "error" not in row and "error" not in row["mpsbasic"], row
    for side in (row, row["mpsbasic"]):  # each side keeps the fastest of its two runs
        assert len(side["runs_ms_per_step"]) == 2
        assert side["ms_per_step"] == min(side["runs_ms_per_step"])
    assert row["mpsbasic"]["particles"] == row["particles"]
    assert row["mpsbasic"]["steps"] == 3 and row["mpsbasic"]["cpu_ms_per_step"] >= 0
    assert row["cpu_ms_per_step"] > 0
    assert row["ratio"] == pytest.approx(row["ms_per_step"] / row["mpsbasic"]["ms_per_step"])
    table = (tmp_path / "out" / "bench.md").read_text()
    assert "## Side by side with MPS-Basic" in table
    assert f"| 0.05 | {row['particles']:,} | " in table
    kept = _settings((tmp_path / "out" / "mpsbasic-input" / "0.05" / "settings.yml").read_text())
    assert float(kept["relaxationCoefficientForPressure"]) == 0.2
    assert json.loads((tmp_path / "out" / "bench.json").read_text())[0]["ratio"] == row["ratio"]


def test_compare_reports_an_mpsbasic_that_stops(tmp_path):
    fake = _fake_mpsbasic(tmp_path / "mps", stop_after=2)
    row = run_compare(tmp_path / "out", ["0.05"], fake, warmup=1, steps=3)[0]
    assert "ratio" not in row
    assert row["mpsbasic"]["error"].startswith("MPS-Basic stopped at step 2")
    assert "failed: MPS-Basic stopped" in (tmp_path / "out" / "bench.md").read_text()


@pytest.mark.parametrize("args, message", [
    (["--compare-mpsbasic", "no-such-mps"], "no such file or directory"),
    (["--compare-mpsbasic", ".", "--threads", "1,2"], "1 thread only"),
    (["--compare-mpsbasic", "."], "not an MPS-Basic checkout"),
])
def test_compare_rejects_bad_input_in_one_line(tmp_path, args, message):
    result = _bench(*args, "--out", tmp_path / "b", cwd=tmp_path)
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "b").exists()


def test_compare_rejects_a_file_that_is_not_executable(tmp_path):
    plain = tmp_path / "mps"
    plain.write_text("")
    os.chmod(plain, 0o644)
    result = _bench("--compare-mpsbasic", plain, "--out", tmp_path / "b", "--sizes", "0.05")
    assert result.returncode == 2 and "neither an MPS-Basic checkout" in result.stderr


def _bench(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mpsflow.cli", "bench", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)
