"""Bad input through the real entry point: one line on stderr naming the value, exit status 2, no traceback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from asciivla.data import dataset, generate

# (id, arguments, what stderr must name); {tmp} is the test's own folder, holding a regular file `afile`.
CASES = [
    ("scene-regime", ["scene", "--regime", "bogus"], "'bogus'"),
    ("render-regime", ["render", "--regime", "bogus", "--out", "{tmp}/f.png"], "'bogus'"),
    ("scene-seed-negative", ["scene", "--seed", "-1"], "--seed -1"),
    ("render-seed-negative", ["render", "--seed", "-1", "--out", "{tmp}/f.png"], "--seed -1"),
    ("scene-seed-past-test", ["scene", "--seed", "3000000000"], "--seed 3000000000"),
    ("render-seed-past-test", ["render", "--seed", "3000000001", "--out", "{tmp}/f.png"], "--seed 3000000001"),
    ("render-out-txt", ["render", "--out", "{tmp}/x.txt"], "{tmp}/x.txt"),
    ("render-scale-zero", ["render", "--scale", "0", "--out", "{tmp}/f.png"], "--scale 0"),
    ("render-scale-negative", ["render", "--scale", "-1", "--out", "{tmp}/f.png"], "--scale -1"),
    ("render-out-unwritable", ["render", "--out", "{tmp}/afile/x.png"], "{tmp}/afile/x.png"),
    ("encode-cols-zero", ["encode", "{image}", "--cols", "0"], "--cols 0"),
    ("encode-cols-negative", ["encode", "{image}", "--cols", "-5"], "--cols -5"),
    ("encode-missing-file", ["encode", "{tmp}/missing.png"], "{tmp}/missing.png: no such file"),
    ("encode-not-an-image", ["encode", "{tmp}/afile"], "{tmp}/afile"),
    ("eval-split", ["eval", "--split", "bogus"], "'bogus'"),
    ("eval-regimes", ["eval", "--regimes", "simple", "bogus"], "bogus"),
    ("eval-policy", ["eval", "--policy", "bogus"], "'bogus'"),
    ("eval-start", ["eval", "--start", "-5"], "--start -5"),
    ("eval-constrained-openai", ["eval", "--policy", "openai:http://127.0.0.1:9", "--constrained"], "--constrained"),
    ("eval-constrained-teacher", ["eval", "--policy", "teacher", "--constrained"], "--constrained"),
    ("generate-mix", ["generate", "--out", "{tmp}/g", "--mix", "bogus=3"], "'bogus=3'"),
    ("generate-teacher", ["generate", "--out", "{tmp}/g", "--teacher", "bogus"], "'bogus'"),
    ("dagger-teacher", ["dagger", "--out", "{tmp}/dg", "--teacher", "bogus"], "'bogus'"),
    ("dagger-collect-teacher", ["dagger-collect", "--policy", "random", "--out", "{tmp}/d", "--teacher", "bogus"], "'bogus'"),
    ("eval-episodes-negative", ["eval", "--episodes-per-regime", "-1", "--out", "{tmp}/ev"], "--episodes-per-regime -1"),
    ("eval-openai-dead", ["eval", "--policy", "openai:http://127.0.0.1:9", "--episodes-per-regime", "1",
                          "--out", "{tmp}/ev"], "http://127.0.0.1:9"),
    ("eval-hf-missing", ["eval", "--policy", "hf:{tmp}/missing/run", "--episodes-per-regime", "1"], "{tmp}/missing/run"),
    ("tokens-missing-data", ["tokens", "--data", "{tmp}/nope"], "{tmp}/nope"),
    ("tokens-bogus-tokenizer", ["tokens", "--data", "{data}", "--tokenizer", "bogus-xyz"], "'bogus-xyz'"),
    ("report-not-a-run", ["report", "{tmp}"], "{tmp}: not an eval"),
    # item 5: damaged or foreign datasets are refused by file before anything reads them
    ("data-verify-truncated", ["data", "verify", "{truncated}"], "{truncated_shard}"),
    ("data-verify-old-version", ["data", "verify", "{old}"], "{old}/manifest.json"),
    ("tokens-truncated", ["tokens", "--data", "{truncated}"], "{truncated_shard}"),
    ("tokens-old-version", ["tokens", "--data", "{old}"], "{old}/manifest.json"),
    ("train-truncated", ["train", "--data", "{truncated}", "--out", "{tmp}/run"], "{truncated_shard}"),
    ("train-old-version", ["train", "--engine", "fast", "--data", "{old}", "--out", "{tmp}/run"], "{old}/manifest.json"),
]


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "asciivla.cli", *args], capture_output=True, text=True, timeout=120, **kw)


@pytest.fixture(scope="module")
def places(tmp_path_factory) -> dict[str, str]:
    """A tiny dataset, a copy with a truncated shard, a copy with an older format_version, and a PNG."""
    import cv2

    from asciivla.core import render
    from asciivla.core.scenes import generate_scene

    root = tmp_path_factory.mktemp("inputs")
    good = root / "data"
    generate.generate(generate.GenerateConfig(out=good, mix="simple=2", shard_episodes=1, rgb=False, workers=1, progress=False))
    truncated = root / "truncated"
    shutil.copytree(good, truncated)
    shard = truncated / json.loads((good / dataset.MANIFEST).read_text())["shards"][1]["file"]
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])  # a torn copy
    old = root / "old"
    shutil.copytree(good, old)
    m = json.loads((old / dataset.MANIFEST).read_text())
    m["format_version"] = min(dataset.READABLE_VERSIONS) - 1  # older than any version this asciivla reads
    (old / dataset.MANIFEST).write_text(json.dumps(m))
    image = root / "frame.png"
    cv2.imwrite(str(image), render.render(generate_scene(0), scale=0.25)[..., ::-1])
    return {"data": str(good), "truncated": str(truncated), "truncated_shard": str(shard), "old": str(old),
            "image": str(image)}


@pytest.mark.parametrize("args,named", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_2(args, named, places, tmp_path):
    (tmp_path / "afile").write_text("not an image, not a folder\n")
    fill = {**places, "tmp": str(tmp_path)}
    r = run(*(a.format(**fill) for a in args), cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert named.format(**fill) in lines[0]
    assert lines[0].startswith(f"asciivla {args[0]}: ")
    assert not (tmp_path / "ev" / "metrics.json").exists()  # nothing half-done is left behind


def test_every_listed_command_has_a_case():
    assert {c[1][0] for c in CASES} >= {"scene", "render", "encode", "eval", "tokens", "report", "data", "train"}


@pytest.mark.parametrize("args", [["--help"], ["scene", "--help"], ["scene", "--seed", "3"]])
def test_a_reader_that_left_is_no_error(args):
    """`asciivla --help | head -1`: stdout's reader is gone before anything is written."""
    rd, wr = os.pipe()
    os.close(rd)
    try:
        r = subprocess.run([sys.executable, "-m", "asciivla.cli", *args], stdout=wr, stderr=subprocess.PIPE, text=True,
                           timeout=120)
    finally:
        os.close(wr)
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_data_verify_accepts_a_good_dataset(places):
    r = run("data", "verify", places["data"])
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"{places['data']}: ok") and "2 shards" in r.stdout


def test_undefined_rates_are_null_not_nan(tmp_path):
    """A reachable-only eval has no unreachable episodes: those rates are null in strict JSON."""
    r = run("eval", "--policy", "teacher", "--regimes", "simple", "--episodes-per-regime", "1", "--out", str(tmp_path / "ev"))
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "ev" / "metrics.json").read_text()
    m = json.loads(text, parse_constant=lambda c: pytest.fail(f"metrics.json holds {c}"))
    assert m["unreachable.detect"] is None and m["unreachable.subtype_acc"] is None
    assert m["reachable.success"] == 100.0
    assert Path(tmp_path / "ev" / "metrics.md").exists()


def test_an_adapter_of_a_retired_profile_is_refused_in_one_line(tmp_path, capsys):
    """An adapter trained on a profile retired in increment 22 (its meta.json says "slots-goal") is refused
    before its model loads, in one line naming what to do, with exit 2."""
    from asciivla.cli import main

    root = Path(__file__).resolve().parents[1]
    old = tmp_path / "old"
    shutil.copytree(root / "models" / "smollm2-135m-ascii", old)
    meta = json.loads((old / "meta.json").read_text())
    (old / "meta.json").write_text(json.dumps({**meta, "profile": "slots-goal"}))
    assert main(["eval", "--policy", f"hf:{old}", "--episodes-per-regime", "1", "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'slots-goal' is retired" in err[0] and "commit that shipped it" in err[0], err
