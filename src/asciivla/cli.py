"""`asciivla <command> [options]`: one entry point, each command a module with `cli_main(argv)`.

Commands are imported only when run, so `asciivla scene` never imports torch. Bad input ends with
one line on stderr naming the value and exit status 2, never a traceback (see `errors.py`).
"""

from __future__ import annotations

import importlib
import os
import sys

from .core import cli_args
from .core.errors import InputError

COMMANDS = {
    "scene": ("asciivla.apps.scene_commands:scene_main", "print a generated scene (JSON or ASCII)"),
    "render": ("asciivla.apps.scene_commands:render_main", "render a scene to a PNG frame"),
    "encode": ("asciivla.apps.scene_commands:encode_main", "print the ASCII raster of any image file"),
    "demo": ("asciivla.apps.demo:cli_main", "closed-loop episodes across the regimes, shown in the terminal"),
    "eval": ("asciivla.cli:eval_main", "closed-loop evaluation with the paper's metric suite"),
    "generate": ("asciivla.data.generate:cli_main", "teacher rollouts -> versioned Parquet dataset (stage 0)"),
    "data": ("asciivla.data.dataset:data_main", "dataset checks: `data verify DIR` (manifest, format version, every shard's sha256)"),
    "tokens": ("asciivla.apps.tokens:cli_main", "prompt+completion token statistics of a dataset"),
    "train": ("asciivla.training.trainer:cli_main", "LoRA fine-tuning of an LLM/VLM on a dataset"),
    "serve": ("asciivla.apps.serve:cli_main", "OpenAI-compatible /v1/chat/completions for a policy"),
    "dagger": ("asciivla.apps.dagger:cli_main", "staged DAgger: rollouts, teacher relabels, training, eval"),
    "dagger-collect": ("asciivla.apps.dagger:collect_main", "one DAgger stage's data: a policy's rollouts relabelled by the teacher"),
    "probe-reading": ("asciivla.apps.reading:cli_main", "entity lists read from the raster, scored against the simulator"),
    "reading-curves": ("asciivla.apps.reading:curves_main", "reading runs' held-out probes side by side: table and plot"),
    "compare": ("asciivla.evaluation.compare:cli_main", "rates with 95 % intervals; two runs paired on the same seeds (McNemar)"),
    "report": ("asciivla.evaluation.report:cli_main", "self-contained HTML report of a run directory"),
    "replay": ("asciivla.evaluation.replay:cli_main", "GIF/MP4 replays of recorded episodes"),
    "play": ("asciivla.apps.play:cli_main", "drive the gripper yourself (pygame window)"),
    "calibrate": ("asciivla.real.cli:calibrate_main", "checkerboard camera calibration -> JSON"),
    "perceive": ("asciivla.real.cli:perceive_main", "raw camera photo -> 96x54 raster (with debug stages)"),
    "deploy": ("asciivla.real.cli:deploy_main", "closed loop on a camera and a robot (sim, ROS 2, Flexiv)"),
}


def _synthetic_camera(spec, scene):
    """`eval --camera synthetic`'s factory: the synthetic rig and perception (real/, loaded only then)."""
    from .real.camera_eval import synthetic_camera

    return synthetic_camera(spec, scene)


def eval_main(argv: list[str]) -> int:
    """`asciivla eval`, with the camera paths of the real-world layer, which evaluation sits below."""
    from .evaluation.evaluate import cli_main

    return cli_main(argv, cameras={"synthetic": _synthetic_camera})


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: asciivla <command> [options]   (asciivla <command> --help for its options)",
             "       asciivla --check <command> [options]   (parse and check the options, run nothing)", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def _expected_errors() -> tuple[type[BaseException], ...]:
    """Errors that mean bad input or an unreachable service, not a bug. Evaluated only when an
    exception reaches `main`, so the CLI itself imports no optional package."""
    errors: list[type[BaseException]] = [InputError, FileNotFoundError, IsADirectoryError, NotADirectoryError,
                                         PermissionError]
    openai = sys.modules.get("openai")
    if openai is not None:  # an endpoint that went away mid-run, after the client's retries
        errors.append(openai.APIConnectionError)
    return tuple(errors)


def _one_line(e: BaseException) -> str:
    if isinstance(e, OSError) and e.filename is not None:
        return f"{e.filename}: {e.strerror}"
    text = " ".join(str(e).split()) or type(e).__name__
    url = getattr(getattr(e, "request", None), "url", None)  # openai's connection errors keep the URL here
    return f"{text} ({url})" if url is not None else text


def _run(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    check = argv[0] == "--check"
    if check:
        argv = argv[1:]
        if not argv:
            print(f"asciivla --check: name a command\n\n{usage()}", file=sys.stderr)
            return 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"asciivla: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    target = COMMANDS[name][0]
    module, func = target.split(":")
    try:
        fn = getattr(importlib.import_module(module), func)
    except ModuleNotFoundError as e:
        if e.name and not e.name.startswith("asciivla"):
            print(f"asciivla {name}: needs the optional package {e.name!r} (pip install 'asciivla[all]')", file=sys.stderr)
            return 2
        raise
    cli_args.CHECK_ONLY = check
    try:
        return int(fn(rest) or 0)
    except cli_args.ArgumentsChecked:
        print(f"asciivla {name}: the options are accepted (--check: nothing was run)")
        return 0
    except _expected_errors() as e:
        print(f"asciivla {name}: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nasciivla {name}: interrupted", file=sys.stderr)
        return 130
    finally:
        cli_args.CHECK_ONLY = False


def main(argv: list[str] | None = None) -> int:
    """Run one command; bad input (`errors.InputError`, a missing file, ...) is one line on stderr and exit 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        try:
            return _run(argv)
        finally:
            sys.stdout.flush()  # a reader that left early (`| head`) shows up here, also after tyro's --help exit
    except BrokenPipeError:
        # Nothing is wrong: point stdout at /dev/null so the interpreter's own flush at exit stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
