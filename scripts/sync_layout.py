#!/usr/bin/env python3
"""Rewrite the parameter indices in esekf/kernel/layout.py from esekf.config.FilterConfig.

The kernel reads parameters by literal index (numba freezes module constants into its
compiled code). After adding, removing or reordering a FilterConfig field, run this script;
tests/test_layout.py fails until the two agree. The numba cache needs no clearing: it is
stamped with every compiled source, layout.py included (esekf.kernel.cache).
"""

from __future__ import annotations

import re
import sys
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from esekf.config import FilterConfig  # noqa: E402

# Fields whose kernel constant is not simply P_<FIELD>: the name says what the number means.
ALIASES = {
    "convention": "P_JPL",
    "error": "P_GLOBAL",
    "mag_mode": "P_MAG_VECTOR",
    "acc_saturation": "P_ACC_SAT",
    "gyr_saturation": "P_GYR_SAT",
    "init_tilt_sigma": "P_INIT_TILT",
    "init_heading_sigma": "P_INIT_HEADING",
    "init_bias_sigma": "P_INIT_BIAS",
}


def constant(name: str) -> str:
    return ALIASES.get(name, "P_" + name.upper())


def block() -> str:
    names = [f.name for f in fields(FilterConfig)]
    return "\n".join([f"{constant(n)} = {i}" for i, n in enumerate(names)] + [f"N_PARAMS = {len(names)}"])


def main() -> int:
    path = ROOT / "esekf" / "kernel" / "layout.py"
    text = path.read_text()
    new, count = re.subn(r"P_JPL = 0\n(?:P_\w+ = \d+\n)*N_PARAMS = \d+", block(), text)
    if count != 1:
        raise SystemExit(f"{path}: parameter block not found")
    if new != text:
        path.write_text(new)
        print(f"rewrote {path}")
    else:
        print("layout already matches FilterConfig")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
