#!/usr/bin/env python3
"""Golden data for src/filter: scipy.signal.butter(..., output="sos") and
sosfiltfilt on fixed inputs. Writes tests/data/filter_golden.json.
Run from the repo root: python3 tests/data/gen_filter_golden.py
"""
import json
import pathlib

import numpy as np
from scipy import signal

rng = np.random.default_rng(20261213)
cases = []
for order, cutoff, fs, n in [(2, 1.0, 60.0, 600), (4, 2.5, 60.0, 240), (3, 5.0, 120.0, 1000), (6, 0.8, 30.0, 400), (1, 3.0, 25.0, 50), (4, 2.5, 60.0, 28)]:
    t = np.arange(n) / fs
    x = 0.1 * np.sin(2 * np.pi * 0.2 * t) + 0.03 * np.sin(2 * np.pi * 7.0 * t + 0.4) + 0.005 * rng.standard_normal(n) + 0.02
    sos = signal.butter(order, cutoff, btype="low", fs=fs, output="sos")
    y = signal.sosfiltfilt(sos, x)
    cases.append(dict(order=order, cutoff_hz=cutoff, fs_hz=fs, x=x.tolist(), y=y.tolist(), sos=sos.tolist()))
out = pathlib.Path(__file__).resolve().parent / "filter_golden.json"
out.write_text(json.dumps(dict(scipy=__import__("scipy").__version__, cases=cases)))
print(f"wrote {out} ({len(cases)} cases)")
