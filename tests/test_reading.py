"""The reading task (acting/reading.py, `asciivla probe-reading`): the ground truth scores 100 %, the slot
parser of the raster meets its measured bound, each mistake costs exactly what it should, the parser takes
any text, and the encodings are deterministic and (cells, rulers) lossless."""

from __future__ import annotations

import json
import math
import random
from dataclasses import replace

import numpy as np
import pytest

from asciivla.acting import prompts, reading
from asciivla.acting.reading import Reading, parse_reading, score_reading
from asciivla.cli import main
from asciivla.core.ascii import cells_from_raster, raster_from_cells
from asciivla.core.errors import InputError
from asciivla.core.jsonl import read_jsonl
from asciivla.core.render import encode_scene
from asciivla.core.scene import REGIMES
from asciivla.core.scenes import generate_scene
from asciivla.core.sim import initial_state
from asciivla.core.splits import split_seed


@pytest.fixture(scope="module")
def states():
    return reading.reading_states("val", 10)


def _truth(s):
    return reading.truth_reading(s.scene, s.state)


def test_states_take_the_regimes_in_turn_with_their_rasters(states):
    assert [s.regime for s in states] == [REGIMES[k % 5] for k in range(10)]
    assert len({s.id for s in states}) == 10
    for s in states:
        assert s.raster == encode_scene(s.scene, s.state)
        assert s.n_obstacles == len(s.scene.obstacles)
    assert reading.reading_states("val", 3) == states[:3]  # a prefix: the same first states whatever n


def test_the_truth_scores_100_percent(states):
    scores = []
    for s in states:
        text = reading.reading_target(s.scene, s.state)
        assert parse_reading(text) == _truth(s)  # the text holds the reading exactly
        scores.append(score_reading(parse_reading(text), _truth(s)))
    a = reading.aggregate(scores)
    assert a["states"] == 10 and a["entities"] > 30 and a["obstacles"] > 10
    assert (a["entity_share"], a["colour_accuracy"], a["obstacle_iou_median"], a["obstacle_iou_good"], a["perfect"]) \
        == (1.0, 1.0, 1.0, 1.0, 1.0)
    assert a["missing"] == a["extra"] == a["obstacles_missing"] == a["obstacles_extra"] == 0


def test_the_truth_is_in_slot_units(states):
    """Entity centres are the grid cells of the exact positions; boxes start on even cells and end on odd
    ones (a raster cell is 2x2 grid cells), inside the 192x108 grid."""
    s = states[0]
    t = _truth(s)
    assert t.gripper == (int(s.state.gripper[0] // 10), int(s.state.gripper[1] // 10))
    for x0, x1, y0, y1 in t.obstacles:
        assert x0 % 2 == y0 % 2 == 0 and x1 % 2 == y1 % 2 == 1
        assert 0 <= x0 < x1 <= 191 and 0 <= y0 < y1 <= 107


def test_the_slot_parser_meets_its_bound(states):
    """What the controller's slot list reads from the raster, scored against the truth. Measured on 200 val
    states (`asciivla probe-reading --policy slots --states 200`): entities 98.3 % (gripper 100, objects
    95.7, targets 100), colours 100 %, obstacle IoU median 1.00 and 100 % >= 0.8, perfect 92.5 %; every miss
    is an object the raster hides (on its own colour's target, or carried onto it). On these 10 states: 100 %."""
    a = reading.aggregate([score_reading(parse_reading(prompts.slot_view(s.raster)), _truth(s)) for s in states])
    assert a["entity_share"] >= 0.95
    assert a["colour_accuracy"] >= 0.98
    assert a["obstacle_iou_median"] >= 0.95 and a["obstacle_iou_good"] >= 0.95
    assert a["extra"] == 0 and a["obstacles_extra"] == 0


def test_a_hidden_object_is_missing_from_the_slot_list_but_not_from_the_truth():
    """An object on the target of its own colour merges into the target's blob: any raster reader misses it."""
    for i in range(50):
        scene = generate_scene(split_seed("val", i), "simple")
        colour = next((o.color for o in scene.objects if scene.target(o.color) is not None), None)
        if colour is not None:
            break
    tgt, st = scene.target(colour), initial_state(scene)
    st = replace(st, objects=tuple((c, (tgt.x, tgt.y) if c == colour else p) for c, p in st.objects))
    truth = reading.truth_reading(scene, st)
    assert (colour, int(tgt.x // 10), int(tgt.y // 10)) in truth.objects
    sc = score_reading(parse_reading(prompts.slot_view(encode_scene(scene, st))), truth)
    assert sc["missing"] == 1 and sc["objects_found"] == sc["objects"] - 1 and sc["extra"] == 0


TRUTH = Reading(gripper=(50, 50), objects=(("red", 10, 10), ("green", 100, 20)), targets=(("blue", 150, 90),),
                obstacles=((0, 9, 40, 59), (120, 139, 0, 19)))


def test_each_mistake_costs_what_it_should():
    perfect = score_reading(TRUTH, TRUTH)
    assert perfect["perfect"] and perfect["found"] == perfect["entities"] == 4

    near = score_reading(replace(TRUTH, objects=(("red", 12, 8), ("green", 100, 20))), TRUTH)
    assert near["found"] == 4 and near["perfect"]  # 2 grid cells off on each axis: still read

    shifted = score_reading(replace(TRUTH, objects=(("red", 13, 10), ("green", 100, 20))), TRUTH)
    assert (shifted["found"], shifted["missing"], shifted["extra"], shifted["near"]) == (3, 1, 1, 4)
    roughly = score_reading(replace(TRUTH, objects=(("red", 18, 2), ("green", 100, 29))), TRUTH)
    assert (roughly["found"], roughly["near"]) == (2, 3)  # 8 grid cells off on each axis is near, 9 is not
    assert (shifted["objects_found"], shifted["colour_checked"], shifted["colour_right"]) == (1, 2, 2)
    assert not shifted["perfect"] and shifted["obstacle_iou"] == [1.0, 1.0]

    recoloured = score_reading(replace(TRUTH, objects=(("blue", 10, 10), ("green", 100, 20))), TRUTH)
    assert (recoloured["found"], recoloured["missing"], recoloured["extra"]) == (3, 1, 1)
    assert (recoloured["colour_checked"], recoloured["colour_right"]) == (3, 2)

    dropped = score_reading(replace(TRUTH, obstacles=TRUTH.obstacles[1:]), TRUTH)
    assert dropped["obstacle_iou"] == [0.0, 1.0] and dropped["obstacles_missing"] == 1
    assert dropped["found"] == 4 and dropped["obstacles_extra"] == 0 and not dropped["perfect"]

    grown = score_reading(replace(TRUTH, obstacles=((0, 9, 40, 63), (120, 139, 0, 19), (60, 61, 60, 61))), TRUTH)
    assert grown["obstacle_iou"] == [0.8333, 1.0] and grown["obstacles_extra"] == 1  # 10x20 cells of 10x24

    no_gripper = score_reading(replace(TRUTH, gripper=None), TRUTH)
    assert (no_gripper["gripper_found"], no_gripper["missing"], no_gripper["found"]) == (0, 1, 3)

    a = reading.aggregate([perfect, shifted, dropped])
    assert a["entity_share"] == 11 / 12 and a["near_share"] == 1.0 and a["obstacle_iou_good"] == 5 / 6 and a["perfect"] == 1 / 3
    assert a["obstacle_iou_median"] == 1.0 and a["missing"] == 1 and a["obstacles_missing"] == 1


def test_span_overlaps_score_each_axis_of_a_box_alone():
    # first box: its rows, columns elsewhere; second box: its columns, half its rows
    pred = replace(TRUTH, obstacles=((60, 69, 40, 59), (120, 139, 10, 19)))
    assert reading.span_overlaps(pred, TRUTH) == [(0.0, 1.0), (1.0, 0.5)]
    assert reading.score_reading(pred, TRUTH)["obstacle_iou"][0] == 0.0  # the box IoU needs both axes at once
    assert reading.span_overlaps(replace(TRUTH, obstacles=()), TRUTH) == [(0.0, 0.0), (0.0, 0.0)]
    assert reading.span_overlaps(TRUTH, replace(TRUTH, obstacles=())) == []
    from asciivla.apps.reading import reading_errors

    rows = [{"truth": reading.format_reading(TRUTH), "prediction": reading.format_reading(pred)}]
    e = reading_errors(rows)
    assert (e["box_x_overlap"], e["box_y_overlap"]) == (0.5, 0.75)
    none = reading_errors([{"truth": reading.format_reading(replace(TRUTH, obstacles=())), "prediction": ""}])
    assert none["box_x_overlap"] is None and none["box_y_overlap"] is None


def test_position_errors_say_how_far_off_each_entity_is():
    pred = replace(TRUTH, gripper=(40, 57), objects=(("red", 13, 10), ("red", 30, 30)), targets=())
    assert reading.position_errors(pred, TRUTH) == [("gripper", 10, 7), ("object", 3, 0)]  # the nearest red; no
    assert reading.position_errors(TRUTH, TRUTH) == [("gripper", 0, 0), ("object", 0, 0), ("object", 0, 0),
                                                     ("target", 0, 0)]  # green object, no blue target guessed
    from asciivla.apps.reading import central_guess, reading_errors, shuffled_truths

    rows = [{"truth": reading.format_reading(TRUTH), "prediction": reading.format_reading(pred)}]
    assert reading_errors(rows) == {"x_error_median": 3.25, "y_error_median": 1.75, "with_a_guess": 0.5,
                                    "near_share": 0.25, "grippers_read": 1, "grippers_true": 1,  # the red object
                                    "box_x_overlap": 1.0, "box_y_overlap": 1.0}  # TRUTH's own boxes
    same = [{"truth": reading.format_reading(replace(TRUTH, gripper=(g, 9))), "prediction": "Gripper: 128,10"}
            for g in (10, 20, 30)]  # a reader that writes one place, whatever the picture shows
    assert (reading_errors(same)["grippers_read"], reading_errors(same)["grippers_true"]) == (1, 3)
    assert reading_errors([dict(r, prediction="Objects: red 1,1") for r in same])["grippers_read"] == 0  # none named
    moved = replace(TRUTH, gripper=(0, 0))  # a step later: the same scene
    other = Reading(gripper=(1, 1), objects=(("red", 2, 2),), targets=(("red", 3, 3),))  # another scene
    null = shuffled_truths([{"truth": reading.format_reading(r), "prediction": ""} for r in (TRUTH, moved, other)])
    assert [parse_reading(r["truth"]) for r in null] == [TRUTH, moved, other]
    assert [parse_reading(r["prediction"]) for r in null] == [other, other, TRUTH]  # another scene's truth each
    assert [parse_reading(r["prediction"]) for r in shuffled_truths(null[:2])] == [moved, TRUTH]  # one scene only
    guess = [parse_reading(r["prediction"]) for r in central_guess(null)]  # one cell, the median of all true ones
    cells = sorted(e[1:] for t in (TRUTH, moved, other) for e in (*t.objects, *t.targets)) \
        + [t.gripper for t in (TRUTH, moved, other)]
    mid = tuple(int(np.median([c[k] for c in cells])) for k in (0, 1))
    assert guess[2] == Reading(gripper=mid, objects=(("red", *mid),), targets=(("red", *mid),))
    assert [sorted(c for c, *_ in g.objects) for g in guess] == [sorted(c for c, *_ in t.objects) for t in (TRUTH, moved, other)]
    assert all(g.obstacles == () and {e[1:] for e in (*g.objects, *g.targets)} <= {mid} for g in guess)


def test_the_parser_reads_what_it_can():
    text = reading.format_reading(TRUTH)
    assert parse_reading(text) == TRUTH
    assert parse_reading(text.replace("\n", " ")) == TRUTH  # one line
    assert parse_reading("  gripper : 50 , 50\nOBJECTS: Red 10,10 (small); green 100,20\nTargets: red none; blue "
                         "150,90\nobstacles: 0-9,40-59 n40 edge left; 139-120,19-0 closed") == TRUTH
    assert parse_reading("Gripper: not seen\nObjects: red 1,2 3,4; blue none") == \
        Reading(None, (("red", 1, 2), ("red", 3, 4)), (), ())
    assert parse_reading("Objects: 5,5 red 1,2\nObstacles: 1-2,3; 4-5,6-7") == \
        Reading(None, (("red", 1, 2),), (), ((4, 5, 6, 7),))


@pytest.mark.parametrize("garbage", [None, 7, b"Gripper: 1,2", ["Gripper: 1,2"], "", "Gripper:", "Gripper: ,",
                                     "Objects: red", "Obstacles: 1-2,3", "9" * 10000, "Gripper: " + "9" * 5000 + ",1",
                                     "Objects: red " + "1," * 3000, "Targets:" * 500, "\x00\xff\n;;;::,,--"])
def test_the_parser_never_raises(garbage):
    assert isinstance(parse_reading(garbage), Reading)


def test_the_parser_never_raises_on_noise():
    rng = random.Random(0)
    alphabet = "Gripper: Objects: Targets: Obstacles: red green blue none 0123456789,;-\n "
    for _ in range(300):
        r = parse_reading("".join(rng.choice(alphabet) for _ in range(rng.randrange(200))))
        assert all(len(e) == 3 for e in r.objects + r.targets)
        assert all(b[0] <= b[1] and b[2] <= b[3] for b in r.obstacles)


def test_the_encodings_are_deterministic_and_cells_and_rulers_lossless(states):
    for s in states[:5]:
        r = s.raster
        for enc in reading.ENCODINGS:
            assert reading.encode(r, enc) == reading.encode(r, enc)
        assert reading.encode(r, "paper") == r
        cells = reading.decode_cells(reading.encode(r, "cells"))
        assert np.array_equal(cells, cells_from_raster(r)) and raster_from_cells(cells) == r
        assert reading.decode_rulers(reading.encode(r, "rulers")) == r
        coarse = reading.decode_cells(reading.encode(r, "cells-48"))
        assert coarse.shape == (27, 48) and np.array_equal(coarse, reading.coarse_cells(cells_from_raster(r)))
    ruled = reading.encode(states[0].raster, "rulers").split("\n")
    assert len(ruled) == 55 and ruled[0].split() == [str(2 * c) for c in range(0, 96, 5)]
    assert ruled[0].index("10") == reading.RULER_WIDTH + 5  # the grid x of column 5 stands above it
    assert [int(line[:3]) for line in ruled[1:]] == list(range(0, 108, 2))


def test_coarse_cells_keep_a_small_entity():
    cells = np.zeros((4, 4), np.uint8)
    cells[0, 0] = 2  # one red cell of four: the raster's 25 % share keeps it
    cells[2:4, 2:4] = 5
    cells[3, 3] = 1
    assert reading.coarse_cells(cells).tolist() == [[2, 0], [0, 5]]


@pytest.mark.smollm2
def test_every_cell_is_one_smollm2_token(states):
    from asciivla.inference.loading import load_tokenizer

    tok = load_tokenizer("smollm2-135m")
    ids = lambda t: tok(t, add_special_tokens=False)["input_ids"]  # noqa: E731
    for ch in reading.CELL_CHARS:
        assert len(ids(ch)) == 1 and len(ids(" ".join([ch] * 96))) == 96
    rows = reading.encode(states[1].raster, "cells").split("\n")
    assert [len(ids(row)) for row in rows] == [96] * 54


def test_records_are_prompt_completion_pairs(states):
    recs = reading.reading_records(states[:2], "rulers")
    assert len(recs) == 2 and set(recs[0]) == {"prompt", "completion"}
    user = recs[0]["prompt"][-1]
    assert user["role"] == "user" and reading.INSTRUCTION in user["content"]
    assert user["content"].endswith(reading.encode(states[0].raster, "rulers"))
    target = reading.reading_target(states[0].scene, states[0].state)
    assert recs[0]["completion"] == [{"role": "assistant", "content": target}]


@pytest.mark.parametrize("args,named", [
    (["--encoding", "nope"], "--encoding 'nope'"), (["--states", "0"], "--states 0"),
    (["--split", "bogus"], "--split 'bogus'"), (["--policy", "teacher"], "--policy 'teacher'"),
    (["--policy", "hf:/no/such/run"], "/no/such/run")])
def test_bad_input_is_one_line_and_exit_2(args, named, capsys):
    argv = ["probe-reading", *(["--policy", "truth"] if "--policy" not in args else []), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("asciivla probe-reading: ") and named in err, err


def test_probe_truth_and_slots_end_to_end(tmp_path, capsys):
    assert main(["probe-reading", "--policy", "truth", "--states", "10", "--out", str(tmp_path / "truth")]) == 0
    m = json.loads((tmp_path / "truth" / "metrics.json").read_text())
    assert m["all"]["states"] == 10 and m["all"]["perfect"] == 1.0 and m["all"]["entity_share"] == 1.0
    assert set(m["by_regime"]) == set(REGIMES) and sum(a["states"] for a in m["by_obstacles"].values()) == 10
    rows = read_jsonl(tmp_path / "truth" / "readings.jsonl")
    assert len(rows) == 10 and rows[0]["truth"] == rows[0]["prediction"]
    assert set(rows[0]) == {"id", "regime", "seed", "t", "obstacles", "truth", "prediction", "scores"}
    out = capsys.readouterr().out
    assert "| all | 10 | 100.0 |" in out and "| narrow |" in out

    assert main(["probe-reading", "--policy", "slots", "--states", "5", "--out", str(tmp_path / "slots")]) == 0
    m = json.loads((tmp_path / "slots" / "metrics.json").read_text())
    assert m["all"]["states"] == 5 and m["all"]["entity_share"] >= 0.95 and m["encoding"] is None
    rows = read_jsonl(tmp_path / "slots" / "readings.jsonl")
    assert rows[0]["prediction"].startswith("Gripper: ")


def test_probe_reads_with_an_hf_model(tmp_path):
    """The hf: path end to end on a tiny random model: prompts in the encoding, greedy text, parsed and scored."""
    from asciivla.apps.reading import ProbeArgs, probe

    probe(ProbeArgs(policy="hf:tiny-qwen3", encoding="rulers", states=2, max_new_tokens=4, out=tmp_path))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["encoding"] == "rulers" and m["all"]["states"] == 2 and m["all"]["entities"] > 0
    assert m["tokens"]["prompt_mean"] > 100 and 1 <= m["tokens"]["completion_max"] <= 4
    rows = read_jsonl(tmp_path / "readings.jsonl")
    assert len(rows) == 2 and all(isinstance(r["prediction"], str) and "prompt" not in r for r in rows)


# ---- training a reader (`asciivla train --engine fast --task reading`) -------------------------------


def _reading_cfg(out, **kw):
    from asciivla.training.trainer import TrainConfig

    base = dict(model="tiny-qwen3", engine="fast", task="reading", encoding="rulers", out=out, max_steps=3,
                batch_size=2, lr=5e-3, reading_examples=6, progress=False, save_minutes=1e9, dtype="fp32")
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture
def short_readings(monkeypatch):
    """The probe's greedy readings cut to 6 tokens: a random tiny model never ends its turn, and 192 tokens
    per probe state are most of a test's time on a busy CPU."""
    monkeypatch.setattr(reading, "MAX_NEW_TOKENS", 6)


@pytest.fixture(scope="module")
def reader(tmp_path_factory):
    """A 3-step reading run of the tiny model (rulers, 6 train states, probes of 2 val states at steps 0 and 3)."""
    from asciivla.training.trainer import train

    mp = pytest.MonkeyPatch()
    mp.setattr(reading, "MAX_NEW_TOKENS", 6)
    try:
        out = tmp_path_factory.mktemp("reader") / "run"
        res = train(_reading_cfg(out, probe_every=3, probe_states=2))
    finally:
        mp.undo()
    return out, res


def test_the_reading_examples_are_train_states_with_their_reading_as_the_only_labels():
    from asciivla.core.splits import split_of
    from asciivla.inference import loading
    from asciivla.training import fast

    tok = loading.load_tokenizer(loading.resolve_model("tiny-qwen3"))
    examples, meta = fast.reading_examples(_reading_cfg(None), tok, "cells-48")
    states = reading.reading_states("train", 6)
    assert {split_of(s.seed) for s in states} == {"train"}
    assert [s.regime for s in states] == [REGIMES[k % 5] for k in range(6)]
    assert meta["split"] == "train" and meta["start"] == 0 and meta["examples"] == 6 and meta["encoding"] == "cells-48"
    for (ids, nc), s in zip(examples, states):
        ids = ids.tolist()
        prompt = loading.chat_prompt(tok, reading.reading_prompt(s.raster, "cells-48"))
        assert tok.decode(ids[:len(ids) - nc]) == prompt  # the chat template's generation prompt, then
        assert tok.decode(ids[len(ids) - nc:]) == reading.reading_target(s.scene, s.state) + tok.eos_token  # the labels
    again, same = fast.reading_examples(_reading_cfg(None), tok, "cells-48")
    assert [e[0].tolist() for e in again] == [e[0].tolist() for e in examples] and same == meta  # as a resume does
    assert fast.reading_examples(_reading_cfg(None), tok, "rulers")[1]["records_sha256"] != meta["records_sha256"]
    with pytest.raises(InputError, match="--max-length 200"):
        fast.reading_examples(_reading_cfg(None, max_length=200), tok, "rulers")


def test_a_reading_run_writes_its_adapter_task_and_learning_curve(reader):
    out, res = reader
    assert res.steps == 3 and len(res.losses) == 3 and all(math.isfinite(v) for v in res.losses)
    assert res.losses[-1] < res.losses[0], res.losses
    assert (out / "adapter_model.safetensors").stat().st_size > 0 and not (out / "state.pt").exists()
    meta = json.loads((out / "meta.json").read_text())
    assert (meta["task"], meta["encoding"], meta["engine"], meta["examples_seen"]) == ("reading", "rulers", "fast", 6)
    assert meta["reading"]["split"] == "train" and meta["reading"]["examples"] == 6 and meta["data"] == []
    assert "profile" not in meta  # an act run's prompt profile: a reader has none
    log = read_jsonl(out / "train_log.jsonl")
    assert [r["examples"] for r in log if "loss" in r] == [2, 4, 6]
    probes = [r for r in log if "probe/n" in r]
    assert [(r["step"], r["examples"], r["probe/n"]) for r in probes] == [(0, 0, 2), (3, 6, 2)]
    for key in ("entity_share", "near_share", "gripper_share", "colour_accuracy", "obstacle_iou_median",
                "obstacle_iou_good", "perfect", "entities", "found", "near", "missing", "extra", "obstacles",
                "obstacles_missing", "obstacles_extra"):
        assert all(f"probe/{key}" in r for r in probes), key
    assert all(r["probe/perfect"] == 0.0 and r["probe/missing"] > 0 for r in probes)  # 6 tokens hold no whole reading
    assert all(r["probe/entities"] == r["probe/found"] + r["probe/missing"] for r in probes)
    kept = read_jsonl(out / "probe_readings.jsonl")  # every probe's readings beside their truths
    truths = [reading.truth_reading(s.scene, s.state) for s in reading.reading_states("val", 2, 500_000_000)]
    assert [(r["step"], r["examples"], r["i"]) for r in kept] == [(0, 0, 0), (0, 0, 1), (3, 6, 0), (3, 6, 1)]
    assert [parse_reading(r["truth"]) for r in kept] == truths * 2 and all(isinstance(r["prediction"], str) for r in kept)
    assert (out / "probe.png").stat().st_size > 0 and (out / "loss.png").stat().st_size > 0


def test_the_reading_probe_scores_as_probe_reading_does(states):
    from asciivla.training.fast import reading_probe_metrics

    truths = [_truth(s) for s in states[:4]]
    texts = [reading.format_reading(t) for t in truths[:3]] + ["Gripper: 1,1"]
    m = reading_probe_metrics(texts, truths)
    a = reading.aggregate([score_reading(parse_reading(x), t) for x, t in zip(texts, truths)])
    assert m["probe/n"] == 4 and m["probe/perfect"] == 0.75 and m["probe/missing"] == a["missing"] > 0
    assert m["probe/entity_share"] == round(a["entity_share"], 4) < 1 and m["probe/colour_accuracy"] == 1.0


def test_a_reading_run_resumes_exactly(tmp_path, short_readings):
    from asciivla.training.trainer import train

    full = train(_reading_cfg(tmp_path / "full"))
    first = train(_reading_cfg(tmp_path / "part", max_minutes=1e-9))  # stopped by its time budget after one step
    assert first.steps == 1 and (tmp_path / "part" / "state.pt").exists()
    with pytest.raises(ValueError, match="other settings"):  # the examples in another encoding are other data
        train(_reading_cfg(tmp_path / "part", encoding="paper"))
    rest = train(_reading_cfg(tmp_path / "part"))  # the examples regenerated: the same losses as the straight run
    assert [r["step"] for r in read_jsonl(tmp_path / "part" / "train_log.jsonl")] == [1, 2, 3]
    assert rest.losses == pytest.approx(full.losses, rel=1e-4)


def test_a_resumed_reading_run_keeps_each_probes_readings_once(tmp_path, short_readings):
    from asciivla.training.trainer import train

    out = tmp_path / "run"

    def cfg(**kw):
        return _reading_cfg(out, probe_every=2, probe_states=2, keep_state=True, **kw)

    train(cfg(max_minutes=1e-9))  # probes at the start and where the time budget stopped it (step 1)
    assert [r["step"] for r in read_jsonl(out / "probe_readings.jsonl")] == [0, 0, 1, 1]
    with open(out / "probe_readings.jsonl", "a") as f:  # a probe after the last save, by a run then killed
        f.write(json.dumps({"step": 2, "examples": 4, "i": 0, "truth": "", "prediction": "killed"}) + "\n")
    train(cfg())  # resumed at step 1: the killed run's row goes, steps 2 and 3 are probed
    train(cfg())  # the finished run again (its state kept): its end probe at step 3 replaces that probe's rows
    kept = read_jsonl(out / "probe_readings.jsonl")
    assert [(r["step"], r["i"]) for r in kept] == [(s, i) for s in (0, 1, 2, 3) for i in (0, 1)]
    assert "killed" not in [r["prediction"] for r in kept]
    train(cfg(fresh=True, max_steps=1, probe_at_start=False))  # a new run in the same directory starts a new file
    assert [r["step"] for r in read_jsonl(out / "probe_readings.jsonl")] == [1, 1]


@pytest.mark.parametrize("args,named", [
    (["--task", "reading", "--data", "data"], "--task reading does not use --data"),
    (["--task", "reading", "--extra-data", "d2", "--profile", "slots"], "--extra-data, --profile"),
    (["--task", "reading", "--objective", "dpo"], "--objective dpo"),
    (["--task", "reading", "--later-steps", "0.5"], "--later-steps"),
    (["--task", "reading", "--encoding", "bogus"], "--encoding 'bogus': choose one of paper, cells, cells-48, rulers"),
    (["--task", "reading", "--reading-examples", "0"], "--reading-examples 0"),
    (["--encoding", "rulers"], "--task act does not use --encoding"),
    (["--task", "act", "--reading-examples", "5"], "--task act does not use --reading-examples"),
    (["--task", "bogus"], "--task 'bogus'"),
])
def test_train_refuses_what_the_task_would_not_use(args, named, tmp_path, capsys):
    assert main(["train", "--engine", "fast", "--model", "tiny-qwen3", "--out", str(tmp_path / "run"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("asciivla train: ") and named in err, err
    assert not (tmp_path / "run").exists()  # refused before anything was loaded or written


def test_a_reading_task_needs_the_fast_engine(tmp_path, capsys):
    assert main(["train", "--task", "reading", "--out", str(tmp_path / "run")]) == 2
    assert "--task reading runs in the fast engine only: add --engine fast" in capsys.readouterr().err


def test_probe_reading_reads_with_the_runs_encoding(reader, tmp_path, capsys):
    out, _ = reader
    assert main(["probe-reading", "--policy", f"hf:{out}", "--states", "2", "--max-new-tokens", "4",
                 "--out", str(tmp_path / "probe")]) == 0
    m = json.loads((tmp_path / "probe" / "metrics.json").read_text())
    assert m["encoding"] == "rulers" and m["all"]["states"] == 2 and m["tokens"]["prompt_mean"] > 100
    assert "(rulers)" in capsys.readouterr().out
    assert main(["probe-reading", "--policy", f"hf:{out}", "--encoding", "rulers", "--states", "1",
                 "--max-new-tokens", "2", "--out", str(tmp_path / "same")]) == 0  # its own encoding, named
    capsys.readouterr()
    assert main(["probe-reading", "--policy", f"hf:{out}", "--encoding", "cells", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--encoding cells" in err and "trained to read rulers" in err, err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("policy", ["truth", "slots"])
def test_probe_reading_refuses_an_encoding_the_policy_would_not_read(policy, tmp_path, capsys):
    assert main(["probe-reading", "--policy", policy, "--encoding", "rulers", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--encoding rulers: --policy {policy}" in err, err


def test_reading_curves_put_the_runs_probes_side_by_side(reader, tmp_path, capsys):
    from asciivla.apps.reading import central_guess, reading_errors, shuffled_truths

    out, _ = reader
    assert main(["reading-curves", str(out), "--out", str(tmp_path / "c")]) == 0
    assert "| rulers | 6 | 2 |" in capsys.readouterr().out
    m = json.loads((tmp_path / "c" / "curves.json").read_text())
    last = [r for r in read_jsonl(out / "train_log.jsonl") if "probe/n" in r][-1]
    row, null, central = m["runs"]  # the run, then the picture-blind readers on the same states
    assert m["at"] == 6 and row["encoding"] == "rulers" and row["examples"] == 6
    assert (row["entities"], row["found"]) == (last["probe/entities"], last["probe/found"])
    assert row["interval"][0] <= 100 * last["probe/entity_share"] <= row["interval"][1]
    assert (tmp_path / "c" / "curves.png").stat().st_size > 0 and "rulers" in (tmp_path / "c" / "curves.md").read_text()
    kept = [r for r in read_jsonl(out / "probe_readings.jsonl") if r["step"] == 3]
    assert row["x_error_median"] == reading_errors(kept)["x_error_median"]  # the readings of that probe, kept
    curve = [(e["examples"], e["x_error_median"]) for e in m["curves"][0]["errors"]]  # and at every probe
    assert curve == [(0, reading_errors([r for r in read_jsonl(out / "probe_readings.jsonl") if r["step"] == 0])
                      ["x_error_median"]), (6, row["x_error_median"])]
    assert "Every probe of every run" in (tmp_path / "c" / "curves.md").read_text()
    a = reading.aggregate([score_reading(parse_reading(r["prediction"]), parse_reading(r["truth"]))
                           for r in shuffled_truths(kept)])
    assert null["null"] == "shuffled truths" and (null["entities"], null["found"]) == (a["entities"], a["found"])
    assert central["null"] == "central guess" and central["x_error_median"] == reading_errors(central_guess(kept))["x_error_median"]
    assert m["curves"][0]["restarts"] == [] and "went on without" not in (tmp_path / "c" / "curves.md").read_text()
    assert main(["reading-curves", str(out), "--at", "3", "--out", str(tmp_path / "early")]) == 0
    early = json.loads((tmp_path / "early" / "curves.json").read_text())["runs"][0]
    assert early["examples"] == 0 and "x_error_median" in early  # step 0's probe, whose readings were kept too
    import shutil

    shutil.copytree(out, tmp_path / "again")  # two runs of one encoding: told apart by their directories
    meta = json.loads((out / "meta.json").read_text())  # the copy went on from its adapter at step 3
    (tmp_path / "again" / "meta.json").write_text(json.dumps({**meta, "restarts": [3]}))
    assert main(["reading-curves", str(out), str(tmp_path / "again"), "--out", str(tmp_path / "two")]) == 0
    md = (tmp_path / "two" / "curves.md").read_text()
    assert f"| rulers ({out.name}) | 6 |" in md and "| rulers (again) | 6 |" in md
    at3 = [r["examples"] for r in read_jsonl(out / "train_log.jsonl") if r.get("step") == 3 and "loss" in r]
    assert json.loads((tmp_path / "two" / "curves.json").read_text())["curves"][1]["restarts"] == at3
    assert f"rulers (again) went on without its optimizer state (--resume-adapter) at {at3[0]} examples" in md


def test_reading_curves_count_the_probe_entities_of_runs_logged_without_them(reader, tmp_path):
    from asciivla.apps.reading import CurvesArgs, curves

    out, _ = reader
    old = tmp_path / "old"
    old.mkdir()
    (old / "meta.json").write_text((out / "meta.json").read_text())
    with open(old / "train_log.jsonl", "w") as f:  # the rows as runs before the probe logged its counts wrote them
        for r in read_jsonl(out / "train_log.jsonl"):
            f.write(json.dumps({k: v for k, v in r.items() if k not in ("probe/entities", "probe/found")}) + "\n")
    row = json.loads((curves(CurvesArgs(runs=[old], out=tmp_path / "c")) / "curves.json").read_text())["runs"][0]
    last = [r for r in read_jsonl(out / "train_log.jsonl") if "probe/n" in r][-1]
    assert (row["entities"], row["found"]) == (last["probe/entities"], last["probe/found"])


@pytest.mark.parametrize("make,named", [
    (lambda d: None, "no meta.json"),
    (lambda d: (d / "meta.json").write_text(json.dumps({"task": "act"})), "not a reading run"),
    (lambda d: ((d / "meta.json").write_text(json.dumps({"task": "reading", "encoding": "rulers"})),
                (d / "train_log.jsonl").write_text(json.dumps({"step": 1, "loss": 1.0}) + "\n")), "no probe rows"),
])
def test_reading_curves_refuse_what_is_no_reading_run_in_one_line(make, named, tmp_path, capsys):
    d = tmp_path / "run"
    d.mkdir()
    make(d)
    assert main(["reading-curves", str(d), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("asciivla reading-curves: ") and named in err, err
    assert not (tmp_path / "c").exists()


def test_the_picture_loss_scores_the_truth_as_training_does():
    """Teacher-forced loss of each true reading after its own picture is the reading task's training loss of
    that example (the same tokens, `fast.reading_examples`); after another scene's picture it differs."""
    import torch

    from asciivla.apps.reading import other_scene, picture_loss, place_labels, section_labels
    from asciivla.evaluation.compare import mcnemar_exact
    from asciivla.inference import loading
    from asciivla.policies import load_policy
    from asciivla.training import fast

    policy = load_policy("hf:tiny-qwen3", max_new_tokens=4)
    states = reading.reading_states("train", 6)
    m = picture_loss(policy, states, "rulers", batch_size=4)
    tok = loading.load_tokenizer(loading.resolve_model("tiny-qwen3"))
    examples, _ = fast.reading_examples(_reading_cfg(None), tok, "rulers")
    with torch.no_grad():
        lp = fast.sequence_logps(policy.model, examples, tok.pad_token_id or tok.eos_token_id, None, "cpu")
    assert [a for a, _ in m["per_state"]] == pytest.approx([-float(v) / e[1] for v, e in zip(lp, examples)], abs=1e-3)
    partner = other_scene([reading.truth_reading(s.scene, s.state) for s in states])
    assert all(j != i for i, j in enumerate(partner)) and m["n"] == 6 and m["own_lower"] <= 6
    assert any(a != b for a, b in m["per_state"])  # another picture changes the loss
    assert mcnemar_exact(m["own_lower"], 6 - m["own_lower"]) == m["sign_p"]
    assert list(m["sections"]) == ["Gripper", "Objects", "Targets", "Obstacles", "end"]  # and per section:
    ids = examples[0][0].tolist()[-examples[0][1]:]
    labels = section_labels(tok, ids)
    assert labels[-1] == "end" and labels[0] == "Gripper" and labels.count("end") == 1
    assert tok.decode([t for t, s in zip(ids, labels) if s == "Targets"]).startswith("Targets: ")
    per_token = fast.token_logps(policy.model, examples, tok.pad_token_id or tok.eos_token_id, None, "cpu")
    assert [sum(t) for t in per_token] == pytest.approx([float(v) for v in lp], abs=1e-3)  # the sequences' sums
    grip = []
    for (x, nc), t in zip(examples, per_token):
        own = [-v for v, s in zip(t, section_labels(tok, x.tolist()[-nc:])) if s == "Gripper"]
        grip.append(sum(own) / len(own))
    assert m["sections"]["Gripper"]["own"] == pytest.approx(sum(grip) / 6, abs=1e-3)
    assert list(m["places"]) == ["words and marks", "leading digits", "last digit"]  # and per digit place:
    lead = []
    for (x, nc), t in zip(examples, per_token):
        own = [-v for v, s in zip(t, place_labels(tok, x.tolist()[-nc:])) if s == "leading digits"]
        lead.append(sum(own) / len(own))
    assert m["places"]["leading digits"]["own"] == pytest.approx(sum(lead) / 6, abs=1e-3)


@pytest.mark.parametrize("model", ["tiny-qwen3", pytest.param("smollm2-135m", marks=pytest.mark.smollm2)])
def test_digit_places_split_each_coordinate_into_its_leading_digits_and_its_last(model):
    from asciivla.apps.reading import place_labels
    from asciivla.inference.loading import load_tokenizer

    tok = load_tokenizer(model)
    ids = tok("Gripper: 32,7\nObstacles: 6-11,104-151; none", add_special_tokens=False)["input_ids"]
    labels = place_labels(tok, ids)
    assert len(labels) == len(ids)
    digits = {name: "".join(c for t, lab in zip(ids, labels) if lab == name for c in tok.decode([t]) if c.isdigit())
              for name in ("leading digits", "last digit")}  # tiny-qwen3 has tokens such as "2,7" and ",10"
    assert digits == {"leading digits": "311015", "last digit": "276141"}
    words = tok.decode([t for t, lab in zip(ids, labels) if lab == "words and marks"])
    assert not any(c.isdigit() for c in words) and "Obstacles" in words


def test_probe_reading_measures_the_picture_loss_alone(tmp_path, capsys):
    assert main(["probe-reading", "--policy", "hf:tiny-qwen3", "--encoding", "paper", "--states", "2",
                 "--picture-loss", "--no-readings", "--out", str(tmp_path / "p")]) == 0
    m = json.loads((tmp_path / "p" / "metrics.json").read_text())
    assert m["picture_loss"]["n"] == 2 and "all" not in m and not (tmp_path / "p" / "readings.jsonl").exists()
    assert "picture loss (mean per reading token, teacher-forced): own picture" in capsys.readouterr().out
    assert main(["probe-reading", "--policy", "hf:tiny-qwen3", "--no-readings", "--out", str(tmp_path / "x")]) == 2
    assert "--no-readings leaves nothing to measure" in capsys.readouterr().err
    assert main(["probe-reading", "--policy", "slots", "--picture-loss", "--out", str(tmp_path / "x")]) == 2
    assert "need an hf: model" in capsys.readouterr().err and not (tmp_path / "x").exists()
