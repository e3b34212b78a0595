"""Stage-0 data generation speed, against a naive baseline measured in the same run.

    python benchmarks/bench_data.py [--episodes 400] [--naive-episodes 120] [--full DIR]

Target (issue 4): the paper's full stage (16,000 episodes) on a 2-core machine in <= 10 minutes,
i.e. >= 26.7 episodes/s. Prints episodes/s for 1 and 2 workers on the paper's mixture (scaled
down), the naive baseline (one process, full-resolution RGB render -> HSV ASCII encode, the
`TeacherPolicy`), their ratio, and the per-step cost of each stage. `--full DIR`
also generates the whole 16,000-episode stage into DIR and reports its wall time and size.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import cv2  # noqa: E402

from asciivla.acting.policy import Observation, TeacherPolicy  # noqa: E402
from asciivla.acting.rollout import EpisodeLog, StepLog, run_episodes  # noqa: E402
from asciivla.core import ascii as A  # noqa: E402
from asciivla.core import dsl, render, sim  # noqa: E402
from asciivla.core.scenes import MIXTURE, generate_scene  # noqa: E402
from asciivla.core.teacher import Teacher  # noqa: E402
from asciivla.data import dataset, generate  # noqa: E402

cv2.setNumThreads(1)


def scaled_mix(n: int) -> str:
    total = sum(MIXTURE.values())
    return ",".join(f"{r}={max(1, round(n * c / total))}" for r, c in MIXTURE.items())


def naive_shard(job: generate.ShardJob) -> list[dict]:
    """The obvious loop: full-resolution colour frame per step, HSV-classified to ASCII and
    area-downsampled for the PNG, the teacher looked up by scene hash. Same records as the fast path."""
    policy = TeacherPolicy()
    rows = []
    for spec in job.specs():
        scene = generate_scene(spec.seed, spec.regime)
        log, state = EpisodeLog(spec, scene), sim.initial_state(scene)
        while not state.done:
            rgb = render.render(scene, state)
            raster = A.encode(rgb)
            acts = tuple(s.action for s in log.steps)
            ob = Observation(scene.instruction, raster, acts, (), render.downsample(rgb), scene, state)
            raw = policy.act([ob])[0]
            new, res = sim.step(scene, state, raw)
            log.steps.append(StepLog(state.t, raster, acts, raw, dsl.format_action(res.action), res.error,
                                     res.event.value, new.outcome.value, state, None, ob.rgb))
            state = new
        log.final = state
        rows += dataset.episode_rows(log, job.stage, job.history, job.rgb)
    dataset.shard_bytes(rows)
    return rows


def timed(fn, *a):
    t = time.perf_counter()
    out = fn(*a)
    return out, time.perf_counter() - t


def breakdown(logs) -> dict[str, float]:
    """Seconds per stage of the fast path, re-running each stage on the recorded episodes."""
    t = dict.fromkeys(("scene", "teacher", "encode", "rgb", "png", "records", "write"), 0.0)
    rows_all = []
    for log in logs:
        _, dt = timed(generate_scene, log.scene.seed, log.scene.regime)
        t["scene"] += dt
        t0 = time.perf_counter()
        teacher = Teacher(log.scene)
        for st in log.steps:
            teacher.act(st.state)
        t["teacher"] += time.perf_counter() - t0
        for st in log.steps:
            t["encode"] += timed(render.encode_scene, log.scene, st.state)[1]
            rgb, dt = timed(lambda: render.downsample(render.render(log.scene, st.state, scale=0.25)))
            t["rgb"] += dt
            t["png"] += timed(dataset.png_bytes, rgb)[1]
        rows, dt = timed(dataset.episode_rows, log, 0, "actions", False)
        t["records"] += dt
        rows_all.append(rows)
    for rows, log in zip(rows_all, logs):  # write the same bytes the shards get (PNGs included)
        for r, st in zip(rows, log.steps):
            r["rgb96_png"] = dataset.png_bytes(st.rgb96)
    t["write"] = timed(dataset.shard_bytes, [r for rows in rows_all for r in rows])[1]
    return t


def run_generate(out: Path, mix: str, workers: int) -> float:
    shutil.rmtree(out, ignore_errors=True)
    # shards of 25 episodes, so a scaled-down mix still spreads evenly over the workers
    cfg = generate.GenerateConfig(out=out, mix=mix, workers=workers, shard_episodes=25, progress=False)
    _, dt = timed(generate.generate, cfg)
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=400, help="episodes for the 1- and 2-worker runs")
    ap.add_argument("--naive-episodes", type=int, default=120, help="episodes for the naive baseline")
    ap.add_argument("--full", type=Path, default=None, help="also generate the full 16,000-episode stage here")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_data_"))
    mix = scaled_mix(a.episodes)
    n = sum(generate.parse_mix(mix).values())
    print(f"mixture {mix} ({n} episodes), {os.cpu_count()} cores")

    # fast path, one process (warm-up shard first so numba/JIT caches are not timed)
    generate.run_shard(generate.shard_jobs(generate.GenerateConfig(out=tmp, mix="simple=2"))[0])
    dt1 = run_generate(tmp / "w1", mix, 1)
    dt2 = run_generate(tmp / "w2", mix, 2)
    same = all((tmp / "w1" / s["file"]).read_bytes() == (tmp / "w2" / s["file"]).read_bytes()
               for s in dataset.read_manifest(tmp / "w1")["shards"])
    m = dataset.read_manifest(tmp / "w1")
    steps = m["totals"]["rows"] / m["totals"]["episodes"]

    # naive baseline on a smaller slice of the same mixture; its shards must equal the fast ones
    nmix = scaled_mix(a.naive_episodes)
    nn = sum(generate.parse_mix(nmix).values())
    jobs = generate.shard_jobs(generate.GenerateConfig(out=tmp, mix=nmix))
    t0 = time.perf_counter()
    naive = [naive_shard(j) for j in jobs]
    dtn = time.perf_counter() - t0
    # same records except the PNG (a full-resolution frame area-averaged vs the 1/4-scale render)
    import io

    import pyarrow.parquet as pq

    strip = lambda rows: [{k: v for k, v in r.items() if k != "rgb96_png"} for r in rows]  # noqa: E731
    fast = [pq.read_table(io.BytesIO(generate.run_shard(j)[0])).to_pylist() for j in jobs]
    naive_ok = [strip(r) for r in naive] == [strip(r) for r in fast]

    eps1, eps2, epsn = n / dt1, n / dt2, nn / dtn
    print(f"\nepisodes/s   naive 1 worker {epsn:6.1f}   fast 1 worker {eps1:6.1f}   fast 2 workers {eps2:6.1f}")
    print(f"speed-up     fast/naive (1 worker) {eps1 / epsn:.2f}x   2 workers/naive {eps2 / epsn:.2f}x   "
          f"(records naive==fast {naive_ok} (PNG aside), bytes 1==2 workers {same})")
    print(f"{steps:.2f} steps/episode; full stage of 16,000 episodes at 2 workers: ~{16000 / eps2 / 60:.1f} min (target <= 10)")
    size = sum(s["bytes"] for s in m["shards"])
    print(f"size on disk {size / n / 1e3:.1f} kB/episode -> ~{size / n * 16000 / 1e6:.0f} MB per stage")

    logs = run_episodes(TeacherPolicy(), jobs[0].specs() + [sp for j in jobs[1:] for sp in j.specs()], want_rgb=True)
    t = breakdown(logs)
    n_steps = sum(len(x.steps) for x in logs)
    total = sum(t.values())
    print(f"\nper-step cost of the fast path ({len(logs)} episodes, {n_steps} steps, 1 core):")
    for k, v in t.items():
        print(f"  {k:<8} {1e3 * v / n_steps:6.2f} ms/step  {100 * v / total:5.1f}%")
    print(f"  {'total':<8} {1e3 * total / n_steps:6.2f} ms/step  = {1e3 * total / len(logs):.1f} ms/episode")

    if a.full is not None:
        shutil.rmtree(a.full, ignore_errors=True)
        cfg = generate.GenerateConfig(out=a.full, workers=2, progress=True)
        _, dt = timed(generate.generate, cfg)
        mf = dataset.read_manifest(a.full)
        size = sum(s["bytes"] for s in mf["shards"])
        print(f"\nfull stage: {mf['totals']['episodes']} episodes, {mf['totals']['rows']} records, "
              f"{len(mf['shards'])} shards, {size / 1e6:.0f} MB, {dt / 60:.2f} min ({mf['totals']['episodes'] / dt:.1f} episodes/s)")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
