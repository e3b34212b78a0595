"""Real-camera perception speed: one synthetic camera photo -> trusted ASCII raster, against the bare
encoder on the same photos, measured in the same run (one core).

    python benchmarks/bench_perceive.py [--quick]

  baseline   `ascii.encode` of the uncropped photo: what a frame costs without calibration, tag
             location and checks, crop, de-noising and the parallax correction
  perceive   `real.pipeline.perceive` with the rig's parallax model: the deploy loop's per-frame cost

Target (the deploy loop's budget beside one ~0.2 s policy decision): perceive median <= 1 s per frame
on one core. The figure is printed with its ratio to the baseline.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402

from asciivla.core import ascii as A  # noqa: E402
from asciivla.core.scene import REGIMES  # noqa: E402
from asciivla.core.scenes import generate_scene  # noqa: E402
from asciivla.core.sim import initial_state  # noqa: E402
from asciivla.real.pipeline import load_config, perceive  # noqa: E402
from asciivla.real.synthetic import SyntheticRig  # noqa: E402
from asciivla.real.workspace import PerceptionError  # noqa: E402

cv2.setNumThreads(1)


def main() -> None:
    quick = "--quick" in sys.argv
    cfg = load_config()
    cases = []
    for k in range(5 if quick else 20):
        scene = generate_scene(100 + k, REGIMES[k % len(REGIMES)])
        rig = SyntheticRig(seed=100 + k)
        cases.append((rig.photo(scene, initial_state(scene)), replace(cfg, parallax=rig.true_parallax())))
    timings = {"baseline": [], "perceive": []}
    refused = 0
    A.encode(cases[0][0])  # warm-up: the encoder's kernel and OpenCV's first calls
    for photo, c in cases:
        t = time.perf_counter()
        A.encode(photo)
        timings["baseline"].append(time.perf_counter() - t)
        t = time.perf_counter()
        try:
            perceive(photo, c)
        except PerceptionError:  # a refusal costs its time too; counted and reported
            refused += 1
        timings["perceive"].append(time.perf_counter() - t)
    base = statistics.median(timings["baseline"])
    print(f"{len(cases)} synthetic photos ({cases[0][0].shape[1]}x{cases[0][0].shape[0]}), one core\n")
    print("| path | median s/frame | x baseline |")
    print("|---|---|---|")
    for name, ts in timings.items():
        m = statistics.median(ts)
        print(f"| {name} | {m:.4f} | {m / base:.1f}x |")
    m = statistics.median(timings["perceive"])
    print(f"\nperceive median {m:.3f} s per frame ({refused} of {len(cases)} refused): "
          f"target <= 1 s {'met' if m <= 1.0 else 'MISSED'}")


if __name__ == "__main__":
    main()
