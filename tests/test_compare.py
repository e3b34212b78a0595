"""`asciivla compare`: Wilson intervals and the paired exact McNemar test on evaluation runs."""

from __future__ import annotations

import json
import math

import pytest

from asciivla.cli import main
from asciivla.core.errors import InputError
from asciivla.evaluation import compare


def test_wilson_interval_matches_known_values():
    lo, hi = compare.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(27.75, abs=0.01)
    lo, hi = compare.wilson(43, 100)
    assert (lo, hi) == (pytest.approx(33.73, abs=0.01), pytest.approx(52.78, abs=0.01))
    lo, hi = compare.wilson(50, 50)
    assert hi == 100.0 and lo == pytest.approx(92.87, abs=0.01)
    assert all(math.isnan(v) for v in compare.wilson(0, 0))


def test_mcnemar_exact_is_the_two_sided_binomial():
    assert compare.mcnemar_exact(0, 0) == 1.0
    assert compare.mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    assert compare.mcnemar_exact(6, 0) == compare.mcnemar_exact(0, 6)
    assert compare.mcnemar_exact(2, 8) == pytest.approx(2 * (1 + 10 + 45) / 1024)
    assert compare.mcnemar_exact(5, 5) == 1.0


def _run(tmp_path, name, outcomes):
    """Episodes 0-11 reachable (complex), 12-14 unreachable (blocked), with the given outcomes."""
    d = tmp_path / name
    d.mkdir()
    rows = []
    for i, out in enumerate(outcomes):
        reach = i < 12
        rows.append({"regime": "complex" if reach else "blocked", "seed": i, "label": "REACHABLE" if reach else "BLOCKED",
                     "outcome": out, "success": out == "success" or (out == "unreachable" and not reach),
                     "declared": "BLOCKED" if out == "unreachable" else None})
    (d / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return d


def test_two_runs_are_paired_on_their_episodes(tmp_path, capsys):
    a = _run(tmp_path, "a", ["collision"] * 10 + ["success"] * 2 + ["unreachable"] * 3)
    b = _run(tmp_path, "b", ["success"] * 10 + ["success"] * 2 + ["unreachable", "unreachable", "stop"])
    rows = {r.rate: r for r in compare.compare([compare.read_episodes(a), compare.read_episodes(b)])}
    s = rows["reachable success"]
    assert (s.k, s.n, s.b, s.c) == ([2, 12], [12, 12], 0, 10) and s.p == pytest.approx(2 / 1024)
    d = rows["unreachable detect"]
    assert (d.k, d.n, d.b, d.c, d.p) == ([3, 2], [3, 3], 1, 0, 1.0)
    assert main(["compare", "--runs", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[1:3] == [  # after "N common episodes": tables.markdown's header and separator
        "| rate | a (% [95 % CI] (k/n)) | b (% [95 % CI] (k/n)) | only first / only second | McNemar p | verdict |",
        "|---|---|---|---|---|---|"]
    line = next(x for x in out.splitlines() if x.startswith("| reachable success |"))
    assert "16.7 [" in line and "(2/12)" in line and "beyond noise" in line
    assert "within noise" in next(x for x in out.splitlines() if x.startswith("| unreachable detect |"))


def test_runs_without_common_episodes_or_files_are_refused(tmp_path):
    a = _run(tmp_path, "a", ["success"])
    with pytest.raises(InputError, match="episodes.jsonl"):
        compare.read_episodes(tmp_path)
    other = compare.read_episodes(a)
    shifted = {(r, s + 100): e for (r, s), e in other.items()}
    with pytest.raises(InputError, match="share no"):
        compare.compare([other, shifted])
    assert main(["compare", "--runs", str(a), str(a), str(a)]) == 2


def test_reachable_success_is_split_by_the_number_of_clauses(tmp_path):
    """The benchmark scene of each seed gives its plan length; episodes whose instruction is not that
    scene's are left out of the clause rows (and only of them)."""
    from asciivla.core.scenes import generate_scene

    rows, want = [], {1: [0, 0], 2: [0, 0], 3: [0, 0]}
    for seed in range(40):
        scene = generate_scene(seed, "simple")
        ok = seed % 3 == 0
        want[len(scene.plan)][0] += ok
        want[len(scene.plan)][1] += 1
        rows.append({"regime": "simple", "seed": seed, "label": "REACHABLE", "instruction": scene.instruction,
                     "outcome": "success" if ok else "timeout", "success": ok, "declared": None})
    rows.append({"regime": "simple", "seed": 99, "label": "REACHABLE", "instruction": "Go somewhere else.",
                 "outcome": "success", "success": True, "declared": None})
    d = tmp_path / "run"
    d.mkdir()
    (d / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    got = {r.rate: (r.k[0], r.n[0]) for r in compare.compare([compare.read_episodes(d)])}
    assert got["reachable success"][1] == 41
    for n, (k, total) in want.items():
        if total:
            assert got[f"reachable success, {n} clause{'s' * (n > 1)}"] == (k, total)
    assert sum(total for _, total in want.values()) == 40 and all(t for _, t in want.values())
