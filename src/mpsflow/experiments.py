"""Digitised experimental reference data shipped with the package.

Surge-front data of the collapse of a water column of width a and height 2a (n^2 = 2):
J.C. Martin, W.J. Moyce (1952), Part IV. An experimental study of the collapse of liquid
columns on a rigid horizontal plane, Phil. Trans. R. Soc. Lond. A 244, 312-324,
doi:10.1098/rsta.1952.0006. Scaling: T = t sqrt(2 g / a), Z = z / a, with z the front distance
from the back wall. Each CSV file in ``mpsflow/data`` starts with its provenance.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from importlib import resources

import numpy as np


@dataclass(frozen=True)
class FrontSeries:
    key: str
    label: str
    source: str
    T: np.ndarray
    Z: np.ndarray
    experimental: bool

    def at(self, T: float | np.ndarray) -> np.ndarray:
        """Z interpolated linearly at the given T."""
        return np.interp(T, self.T, self.Z)


_SERIES = {
    "mm-lethe": ("martin_moyce_n2_2_lethe_koshizuka.csv",
                 "Martin & Moyce 1952 (as in Koshizuka & Oka 1996; Lethe copy)", True),
    "mm-dualsphysics": ("koshizuka_oka_1996_exp_dualsphysics.csv",
                        "Martin & Moyce 1952 (as in Koshizuka & Oka 1996; DualSPHysics copy)", True),
    "mm-a1125": ("martin_moyce_n2_2_a1125in_pysph.csv",
                 "Martin & Moyce 1952, a = 1.125 in (PySPH digitisation)", True),
    "mm-a225": ("martin_moyce_n2_2_a225in_pysph.csv",
                "Martin & Moyce 1952, a = 2.25 in (PySPH digitisation)", True),
    "ko1996": ("koshizuka_oka_1996_pysph.csv",
               "Koshizuka & Oka 1996 curve (PySPH; probably their MPS result)", False),
}


def _read(name: str) -> tuple[list[str], dict[str, np.ndarray]]:
    text = (resources.files("mpsflow") / "data" / name).read_text(encoding="utf-8")
    comments = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("#")]
    body = "\n".join(ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#"))
    rows = list(csv.DictReader(io.StringIO(body)))
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    return comments, cols


def front_series(key: str) -> FrontSeries:
    name, label, experimental = _SERIES[key]
    comments, cols = _read(name)
    return FrontSeries(key=key, label=label, source=" ".join(comments), T=cols["T"],
                       Z=cols["Z"], experimental=experimental)


def martin_moyce_series() -> list[FrontSeries]:
    """Every experimental Martin & Moyce series."""
    return [front_series(k) for k, (_, _, exp) in _SERIES.items() if exp]


def all_front_series() -> list[FrontSeries]:
    return [front_series(k) for k in _SERIES]


# ---------------------------------------------------------------------- the front comparison
# One front comparison for every study and test (issue 15): Z of the clean front (the
# instrument front_x_clean, fluid particles with at least output.min_neighbours fluid
# neighbours, so that droplets ahead of the surge do not count) against every Martin & Moyce
# set at these T, with one tolerance on |dZ|. The experimental sets spread by about 3 %, and
# simulated fronts typically lead them by up to about 20 % near Z = 1.5 because the gate's
# opening is not modelled (mps-notes 2.1): 0.35 is 20 % of Z at T = 1.5 and 12 % at T = 2.5.
FRONT_TIMES = (1.0, 1.5, 2.0, 2.5)
FRONT_TOLERANCE = 0.35


def front_errors(T: np.ndarray, Z: np.ndarray) -> dict[str, float]:
    """Largest |dZ| over :data:`FRONT_TIMES` against each Martin & Moyce set (by key)."""
    return {s.key: max(abs(float(np.interp(t, T, Z)) - float(s.at(t))) for t in FRONT_TIMES)
            for s in martin_moyce_series()}

