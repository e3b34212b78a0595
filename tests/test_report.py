"""`asciivla report`: a self-contained HTML file with the tables, figures and replays of a small run."""

import base64
import json
import re
import shutil

import pytest

from asciivla.acting.rollout import run_episodes
from asciivla.evaluation.evaluate import PAPER_ROWS, episode_specs, write_results
from asciivla.evaluation.report import build_report, cli_main
from asciivla.policies import load_policy

IMG = re.compile(r"<img[^>]*alt='([^']*)'[^>]*src='data:image/(png|gif);base64,([A-Za-z0-9+/=]+)'")


@pytest.fixture(scope="module")
def report_extra():
    """Figures (matplotlib), GIF replays (imageio) and their text panels (PIL): the [report] extra."""
    for module in ("matplotlib", "imageio", "PIL"):
        pytest.importorskip(module, reason="the report's figures and replays need the [report] extra")


@pytest.fixture(scope="module")
def eval_run(tmp_path_factory, report_extra):
    d = tmp_path_factory.mktemp("eval_random")
    write_results(d, run_episodes(load_policy("random"), episode_specs("test", 2)), "random", {"policy": "random"})
    return d


def _images(doc: str) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for alt, kind, data in IMG.findall(doc):
        raw = base64.b64decode(data)
        assert raw[:4] == (b"GIF8" if kind == "gif" else b"\x89PNG"), alt
        out.setdefault(alt.split(" ")[0], []).append(raw)
    return out


def test_eval_report_content(eval_run):
    path = build_report(eval_run, gallery=4, scale=0.2)
    doc = path.read_text()
    assert path == eval_run / "report.html"
    # Self-contained: no external resources.
    assert not re.search(r"(src|href)=['\"](?!data:)", doc)
    # The metric table: this run's row and every paper Stage-20 row, six paper columns.
    table = doc[doc.index("<table class=metrics>"): doc.index("</table>")]
    assert "<td>random</td>" in table
    for name in PAPER_ROWS:
        assert f"paper (Stage 20): {name}" in table
    assert table.count("<th>") == 7
    m = json.loads((eval_run / "metrics.json").read_text())
    assert f"<td>{m['reachable.collision']:.1f}</td>" in table
    assert "<table class=regimes>" in doc and "unreachable-narrow" in doc
    imgs = _images(doc)
    assert len(imgs["per-regime"]) == 1 and len(imgs["per-regime"][0]) > 2000
    assert len(imgs["replay"]) == 4 and all(len(g) > 5000 for g in imgs["replay"])
    # Failures first, each with its first divergence from the teacher.
    cards = re.findall(r"<div class='ep (ok|fail)'>", doc)
    assert cards == sorted(cards, key=lambda c: c == "ok") and cards[0] == "fail"
    assert doc.count("First divergence from the teacher at <b>step") == cards.count("fail")
    assert "DAgger stages" not in doc and "Training loss" not in doc


@pytest.mark.usefixtures("report_extra")
def test_teacher_run_matches_the_teacher_everywhere(tmp_path):
    write_results(tmp_path, run_episodes(load_policy("teacher"), episode_specs("test", 1, ("simple", "blocked"))), "teacher")
    doc = build_report(tmp_path, scale=0.2).read_text()
    assert doc.count("matched the teacher's at every step") == 2
    assert "0 failed" in doc


def test_dagger_run_with_stages_loss_and_meta(eval_run, tmp_path):
    run = tmp_path / "dagger"
    for k in range(3):
        shutil.copytree(eval_run, run / f"stage{k:02d}" / "eval_test")
    m = json.loads((eval_run / "metrics.json").read_text())
    stages = [{"stage": k, "train": {"reachable.success": 10.0 * k, "macro_success": 5.0 * k},
               "test": {"reachable.success": 8.0 * k, "macro_success": 4.0 * k, "unreachable.detect": m["unreachable.detect"]},
               "n_records": 100 * k} for k in range(3)]
    (run / "stages.json").write_text(json.dumps(stages))
    (run / "train_log.jsonl").write_text("".join(json.dumps({"step": i, "loss": 2.0 / (i + 1), "lr": 1e-4}) + "\n" for i in range(20)) + "{broken")
    (run / "meta.json").write_text(json.dumps({"model": "tiny", "config": {"lr": 1e-4}}))
    out = tmp_path / "r.html"
    assert cli_main([str(run), "--out", str(out), "--gallery", "2", "--scale", "0.2"]) == 0
    doc = out.read_text()
    imgs = _images(doc)
    assert {"per-regime", "stage-wise", "loss", "replay"} <= imgs.keys()
    assert len(imgs["replay"]) == 2
    assert "<table class=stages>" in doc and "test.reachable.success" in doc and "train.macro_success" in doc
    assert doc.count("stage0") >= 3 and "stage02/eval_test (random)" in doc  # one metric row per stage
    assert "Episodes (stage02/eval_test)" in doc
    assert "<td>config.lr</td>" in doc


@pytest.mark.usefixtures("report_extra")
def test_training_run_with_only_a_loss_png(tmp_path):
    from asciivla.evaluation.report import _plt

    plt = _plt()
    fig, ax = plt.subplots()
    ax.plot([1, 2, 3])
    fig.savefig(tmp_path / "loss.png")
    doc = build_report(tmp_path).read_text()
    assert "Training loss" in doc and "Metrics" not in doc
    assert len(_images(doc)["loss"][0]) > 1000


def test_missing_run_dir(tmp_path, capsys):
    assert cli_main([str(tmp_path / "nope")]) == 2
    assert "no run directory" in capsys.readouterr().err


@pytest.mark.usefixtures("report_extra")
def test_eval_cli_then_report_cli(tmp_path, capsys):
    from asciivla.evaluation.evaluate import cli_main as eval_main

    run = tmp_path / "eval"
    assert eval_main(["--policy", "teacher", "--episodes-per-regime", "1", "--regimes", "simple", "narrow",
                      "--out", str(run)]) == 0
    assert cli_main([str(run), "--gallery", "1", "--scale", "0.2"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    doc = (run / "report.html").read_text()
    assert printed.endswith("report.html") and "<td>teacher</td>" in doc and len(_images(doc)["replay"]) == 1


@pytest.mark.usefixtures("report_extra")
def test_before_and_after_pairs_the_common_episodes(eval_run, tmp_path):
    """The teacher after a random policy on the same seeds: every random collision is avoided, every other
    random failure fixed, no success lost; the changed episodes are replayed side by side."""
    after = tmp_path / "teacher"
    write_results(after, run_episodes(load_policy("teacher"), episode_specs("test", 2)), "teacher", {"policy": "teacher"})
    before = {(r["regime"], r["seed"]): r for r in map(json.loads, (eval_run / "episodes.jsonl").read_text().splitlines())}
    collided = sum(r["outcome"] == "collision" for r in before.values())
    fixed = sum(not r["success"] and r["outcome"] != "collision" for r in before.values())
    assert collided + fixed > 0
    doc = build_report(after, gallery=0, scale=0.2, before=eval_run, pairs=3).read_text()
    section = doc[doc.index("<h2>Before and after: random &rarr; teacher, 10 common episodes"):]
    assert f"<tr><td>collision avoided</td><td>{collided}</td></tr>" in section
    assert f"<tr><td>failure fixed</td><td>{fixed}</td></tr>" in section
    assert "<tr><td>success lost</td><td>0</td></tr>" in section
    assert section.count("<b>before</b> (random)") == min(3, collided + fixed) == section.count("<b>after</b> (teacher)")
    first = "collision avoided" if collided else "failure fixed"
    assert section.index(f"<h3>{first}:") == min(section.index(f"<h3>{n}:") for n in ("collision avoided", "failure fixed") if f"<h3>{n}:" in section)
    assert len(_images(doc)["replay"]) == 2 * min(3, collided + fixed)


def test_before_needs_common_episodes(eval_run, tmp_path, capsys):
    other = tmp_path / "other"
    write_results(other, run_episodes(load_policy("random"), episode_specs("val", 1)), "random", {"policy": "random"})
    assert cli_main([str(eval_run), "--before", str(other)]) == 2
    assert "no (regime, seed) episode in common" in capsys.readouterr().err
    assert cli_main([str(eval_run), "--before", str(tmp_path / "nope")]) == 2
    assert "no episodes.jsonl there" in capsys.readouterr().err
