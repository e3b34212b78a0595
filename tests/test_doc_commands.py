"""Every `asciivla` command line the scaling and serving documents show is one the CLI accepts.

The GPU and cluster commands cannot run here, so each is parsed with `asciivla --check` (the command's
own flag parser and checks, nothing run): a renamed or removed flag in the code fails here, not on the
first user's GPU node. `asciivla --check` itself is tested to refuse what the command refuses.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from asciivla.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOCS = ("docs/scaling.md", "docs/serving.md", "docs/training.md", "docs/wording.md")
ENV = re.compile(r"^[A-Z_][A-Z0-9_]*=\S*$")


def _code_lines(text: str) -> list[str]:
    """The command lines of the unlabelled (shell) fenced blocks: comments dropped, a line ending in a
    backslash joined to the next."""
    lines, inside, label, pending = [], False, "", ""
    for line in text.splitlines():
        if line.startswith("```"):
            inside, label = not inside, line[3:].strip()
            continue
        if not inside or label:
            continue
        code = line.split(" #")[0].rstrip()
        if code.endswith("\\"):
            pending += code[:-1] + " "
            continue
        lines.append(" ".join((pending + code).split()))
        pending = ""
    return [l for l in lines if l]


def _asciivla_argv(line: str) -> list[str] | None:
    """The argument list after `asciivla` (or `-m asciivla.cli`), env assignments and launchers dropped;
    None for lines that run something else."""
    words = shlex.split(line.split(" | ")[0].split(" && ")[0])
    while words and ENV.match(words[0]):
        words = words[1:]
    if not words:
        return None
    if words[0] in ("asciivla", ".venv/bin/asciivla"):
        return words[1:]
    if "asciivla.cli" in words:  # torchrun ... -m asciivla.cli train ..., accelerate launch ... -m asciivla.cli
        return words[words.index("asciivla.cli") + 1:]
    return None


def _documented() -> list[tuple[str, list[str]]]:
    found = []
    for doc in DOCS:
        for line in _code_lines((ROOT / doc).read_text()):
            if "..." in line or "[options]" in line:  # a synopsis with placeholders, not a command to run
                continue
            argv = _asciivla_argv(line)
            if argv:
                found.append((doc, argv))
    return found


COMMANDS = _documented()


def test_the_documents_show_commands():
    docs = {doc for doc, _ in COMMANDS}
    assert {"docs/scaling.md", "docs/serving.md"} <= docs
    assert len(COMMANDS) >= 8


@pytest.mark.parametrize("doc,argv", COMMANDS, ids=[f"{d.split('/')[-1]}:{' '.join(a)[:60]}" for d, a in COMMANDS])
def test_every_documented_command_is_accepted(doc, argv, capsys, tmp_path, monkeypatch):
    argv = [a for a in argv if not (a.startswith("[") or a.endswith("]"))]  # [--host 0.0.0.0]: optional parts
    # run where a user of the document stands: the repository's models/, and the run directories that
    # earlier commands of the document make (`hf:runs/...`) present, empty
    monkeypatch.chdir(tmp_path)
    (tmp_path / "models").symlink_to(ROOT / "models")
    for a in argv:
        if a.startswith("hf:runs/"):
            (tmp_path / a[3:]).mkdir(parents=True)
    assert main(["--check", *argv]) == 0, f"{doc}: asciivla {' '.join(argv)}\n{capsys.readouterr().err}"
    assert "nothing was run" in capsys.readouterr().out


def test_check_refuses_what_the_command_refuses(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:  # tyro's own exit for an unknown flag
        main(["--check", "eval", "--policy", "teacher", "--no-such-flag"])
    assert e.value.code == 2
    capsys.readouterr()
    # a value the command's own check refuses: one line, exit 2, as without --check
    assert main(["--check", "probe-reading", "--policy", "truth", "--encoding", "no-such-encoding"]) == 2
    assert "--encoding" in capsys.readouterr().err
    assert main(["--check"]) == 2
    # and nothing was run: no run directory appeared
    assert main(["--check", "eval", "--policy", "teacher", "--out", str(tmp_path / "ev")]) == 0
    assert not (tmp_path / "ev").exists()
