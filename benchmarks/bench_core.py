"""Core speed figures, each against a naive baseline measured in the same run (one core).

    python benchmarks/bench_core.py [--quick]

Targets (issues 2 and 3): full-resolution 1920x1080 RGB->ASCII encode median <= 5 ms; simulator
observation (render + encode) >= 500/s per core on the fast path, agreeing with the full-resolution
HSV reference on >= 99.5% of cells; one swept-disk collision check <= 20 us; teacher decision median
<= 5 ms; certified scene generation <= 50 ms median.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402

from asciivla.core import ascii as A  # noqa: E402
from asciivla.core import planner as pl  # noqa: E402
from asciivla.core import render, sim  # noqa: E402
from asciivla.core.scene import REGIMES  # noqa: E402
from asciivla.core.scenes import generate_scene, plan_points  # noqa: E402
from asciivla.core.splits import split_seed  # noqa: E402
from asciivla.core.teacher import Teacher  # noqa: E402

cv2.setNumThreads(1)


def median_s(fn, n):
    fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def naive_encode(rgb, cols=96, rows=54):
    """The obvious OpenCV way: HSV convert, one inRange mask per class, area-resize each, vote."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)  # H in 0..255
    deg = lambda d: int(round(d * 255 / 360))  # noqa: E731
    masks = {
        A.OBSTACLE: cv2.inRange(hsv, (0, 0, 0), (255, 255, 76)),
        A.GRIPPER: cv2.inRange(hsv, (0, 0, 204), (255, 63, 255)),
        A.RED: cv2.inRange(hsv, (0, 90, 77), (deg(20), 255, 255)) | cv2.inRange(hsv, (deg(335), 90, 77), (255, 255, 255)),
        A.GREEN: cv2.inRange(hsv, (deg(85), 90, 77), (deg(160), 255, 255)),
        A.BLUE: cv2.inRange(hsv, (deg(200), 90, 77), (deg(260), 255, 255)),
    }
    counts = np.zeros((rows, cols, A.N_CLASSES))
    for k, m in masks.items():
        counts[..., k] = cv2.resize(m, (cols, rows), interpolation=cv2.INTER_AREA) / 255.0
    counts[..., 0] = np.clip(1 - counts[..., 1:].sum(axis=2), 0, 1)
    return A.raster_from_cells(A.cells_from_counts(counts))


def agreement(a: str, b: str) -> float:
    x, y = np.frombuffer(a.encode(), np.uint8), np.frombuffer(b.encode(), np.uint8)
    return float((x == y).mean())


def main(quick: bool = False) -> dict:
    n = 10 if quick else 40
    out = {}
    scenes = [generate_scene(split_seed("test", i), r) for i in range(3 if quick else 8) for r in REGIMES]
    frames = [render.render(s) for s in scenes]

    # 1. full-resolution encode
    t_fast = np.median([median_s(lambda f=f: A.encode(f), n) for f in frames[:5]])
    t_naive = np.median([median_s(lambda f=f: naive_encode(f), max(n // 4, 3)) for f in frames[:5]])
    t_ref = median_s(lambda: A.encode_reference(frames[0]), 3)
    out["encode_ms"] = t_fast * 1e3
    print(f"full-res 1920x1080 encode: {t_fast*1e3:.2f} ms median (naive OpenCV HSV {t_naive*1e3:.2f} ms, "
          f"x{t_naive/t_fast:.1f} faster; NumPy reference {t_ref*1e3:.1f} ms)   target <= 5 ms")

    # 2. simulator observation: fast path vs render RGB + full-res encode, and their agreement
    def obs_fast():
        for s in scenes[:5]:
            render.encode_scene(s)

    def obs_naive():
        for s in scenes[:5]:
            naive_encode(render.render(s))

    tf = median_s(obs_fast, n) / 5
    tn = median_s(obs_naive, max(n // 4, 3)) / 5
    rng = np.random.default_rng(0)
    agree = []
    for s in scenes:
        st = sim.initial_state(s)
        t = Teacher(s)
        for _ in range(3):  # also mid-episode states, with a carried object
            agree.append(agreement(render.encode_scene(s, st), A.encode(render.render(s, st))))
            if st.done:
                break
            st, _ = sim.step(s, st, t.act(st))
        del rng
        rng = np.random.default_rng(len(agree))
    out["obs_per_s"] = 1 / tf
    out["fast_agreement_pct"] = 100 * float(np.mean(agree))
    print(f"simulator observation (render+encode): {1/tf:.0f}/s per core fast path (naive {1/tn:.0f}/s, x{tn/tf:.1f}); "
          f"agreement with full-res HSV reference {100*np.mean(agree):.2f}% of cells (min {100*min(agree):.2f}%)   "
          "target >= 500/s, >= 99.5%")

    # 3. swept-disk collision check
    s = max(scenes, key=lambda sc: len(sc.obstacles))
    p0 = (s.gripper.x, s.gripper.y)
    ends = np.random.default_rng(1).uniform([0, 0], [1920, 1080], (500, 2))
    t_one = median_s(lambda: [sim.swept_collides(s, p0, tuple(e), 45.0) for e in ends[:100]], n) / 100
    t_batch = median_s(lambda: sim.swept_collides_many(s, p0, ends, 45.0), n) / len(ends)
    polys = [o.geometry() for o in s.obstacles]

    def naive_check():
        for e in ends[:100]:
            cap = shapely.LineString([p0, tuple(e)]).buffer(45.0)
            any(cap.intersects(p) for p in polys)

    t_nv = median_s(naive_check, max(n // 4, 3)) / 100
    out["collision_us"] = t_one * 1e6
    print(f"swept-disk collision check ({len(s.obstacles)} obstacles): {t_one*1e6:.1f} us single, {t_batch*1e6:.1f} us batched "
          f"(naive buffer+intersects {t_nv*1e6:.1f} us, x{t_nv/t_one:.1f})   target <= 20 us")

    # 4. teacher decision
    dts, dts_naive = [], []
    for sc in scenes:
        te = Teacher(sc)
        st = sim.initial_state(sc)
        while not st.done:
            t0 = time.perf_counter()
            a = te.act(st)
            dts.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            Teacher(sc).act(st)  # baseline: rebuild the configuration space at every decision
            dts_naive.append(time.perf_counter() - t0)
            st, _ = sim.step(sc, st, a)
    out["teacher_ms"] = float(np.median(dts) * 1e3)
    print(f"teacher decision: {np.median(dts)*1e3:.2f} ms median, p99 {np.percentile(dts, 99)*1e3:.2f} ms "
          f"(rebuilding the c-space each call {np.median(dts_naive)*1e3:.2f} ms, x{np.median(dts_naive)/np.median(dts):.1f})   target <= 5 ms")

    # 5. certified scene generation
    gen = {}
    for r in REGIMES:
        gen[r] = [median_s(lambda i=i, r=r: generate_scene(split_seed("val", 1000 + i), r), 1) for i in range(5 if quick else 20)]
    allt = [t for v in gen.values() for t in v]
    cs_naive = median_s(lambda: _naive_certify(scenes[6]), 2)
    cs_fast = median_s(lambda: pl.CSpace.of(scenes[6]).connected(45.0, plan_points(scenes[6])[0], plan_points(scenes[6])[1:]), 5)
    out["generate_ms"] = float(np.median(allt) * 1e3)
    print("certified scene generation: " + ", ".join(f"{r} {np.median(v)*1e3:.1f}" for r, v in gen.items())
          + f" ms median; all regimes {np.median(allt)*1e3:.1f} ms (one connectivity certificate {cs_fast*1e3:.1f} ms vs "
          f"exact-buffer rasterised {cs_naive*1e3:.1f} ms, x{cs_naive/cs_fast:.1f})   target <= 50 ms")
    return out


def _naive_certify(scene):
    xs, ys = np.meshgrid(np.arange(2, 1920, 4.0), np.arange(2, 1080, 4.0))
    grown = shapely.union_all([o.geometry() for o in scene.obstacles]).buffer(45.0)
    blocked = shapely.contains_xy(grown, xs.ravel(), ys.ravel()).reshape(xs.shape)
    return cv2.connectedComponents((~blocked).astype(np.uint8))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
