"""Smoke-test every core command with tiny budgets, through the real entry point."""

import json
import subprocess
import sys

import cv2

from asciivla.cli import COMMANDS, main


def run(*args):
    return subprocess.run([sys.executable, "-m", "asciivla.cli", *args], capture_output=True, text=True, timeout=300)


def test_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:4] == ["usage: asciivla <command> [options]   (asciivla <command> --help for its options)",
                         "       asciivla --check <command> [options]   (parse and check the options, run nothing)",
                         "", "commands:"]
    assert [ln.split(None, 1) for ln in lines[4:]] == [[name, text] for name, (_, text) in COMMANDS.items()]
    assert main(["nope"]) == 2
    assert capsys.readouterr().err.startswith("asciivla: unknown command 'nope'\n\nusage: asciivla <command>")


def test_scene_json_and_ascii():
    r = run("scene", "--seed", "4", "--regime", "narrow", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["format_version"] == 1 and d["label"] == "NARROW"
    r = run("scene", "--seed", "4")
    assert r.returncode == 0 and "@" in r.stdout


def test_render_then_encode(tmp_path):
    png = tmp_path / "f.png"
    r = run("render", "--seed", "2", "--out", str(png))
    assert r.returncode == 0, r.stderr
    assert cv2.imread(str(png)).shape == (1080, 1920, 3)
    r = run("encode", str(png), "--cols", "48", "--rows", "27")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.rstrip("\n").split("\n")
    assert len(lines) == 27 and all(len(x) == 48 for x in lines)
    assert any(c in r.stdout for c in "-|/\\")
    r = run("encode", str(png), "--cols", "48", "--rows", "27", "--no-edges")
    assert r.returncode == 0 and not any(c in r.stdout for c in "-|/\\")
    r = run("encode", str(tmp_path / "missing.png"))
    assert r.returncode == 2 and "cannot read" in r.stderr


def test_eval_and_demo(tmp_path):
    r = run("eval", "--policy", "teacher", "--episodes-per-regime", "2", "--out", str(tmp_path / "ev"))
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["macro_success"] == 100.0 and m["counts.episodes"] == 10
    r = run("demo", "--policy", "teacher", "--out", str(tmp_path / "demo"), "--no-color")
    assert r.returncode == 0, r.stderr
    # the shield is on by default, as in `deploy`, and the header says so
    # the shield and the guard are on by default, as in `deploy`, and the header says so
    assert r.stdout.splitlines()[0] == (f"asciivla demo: policy teacher+shield+guard, shield on, as deploy runs it, "
                                        f"progress guard on, as deploy runs it, "
                                        f"5 episodes (1 per regime), run dir {tmp_path / 'demo'}")
    # the teacher offers no other candidates: the guard has nothing to replace, and says so
    assert "\nprogress guard: 0 repeated MOVEs replaced by the model's next candidate\n" in r.stdout
    assert "\nshield: 0 detours, 0 stops\n" in r.stdout and "5/5 episodes succeeded with policy teacher+shield+guard." in r.stdout
    assert len(list((tmp_path / "demo").glob("*/step00.png"))) == 5
    # piped: one line per step, no rasters; --full-frames prints every frame
    steps = [ln for ln in r.stdout.splitlines() if ln.startswith("step ")]
    assert len(steps) == sum(len(json.loads(p.read_text())["actions"]) for p in (tmp_path / "demo").glob("*/episode.json"))
    assert len(r.stdout.splitlines()) < 2 * len(steps) + 20
    r = run("demo", "--policy", "teacher", "--out", str(tmp_path / "demo2"), "--no-frames", "--full-frames", "--no-shield",
            "--no-guard")
    assert r.returncode == 0 and r.stdout.count(" frame ") > len(steps) and "@" in r.stdout
    assert r.stdout.startswith("asciivla demo: policy teacher, shield off (--no-shield), progress guard off "
                               "(--no-guard), 5 episodes")
    assert "shield:" not in r.stdout and "progress guard:" not in r.stdout
    assert "5/5 episodes succeeded with policy teacher." in r.stdout
