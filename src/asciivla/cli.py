"""`asciivla <command> [options]`: one entry point, each command a module with `cli_main(argv)`.

Commands are imported only when run, so `asciivla scene` never imports torch.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "scene": ("asciivla.cli_core:scene_main", "print a generated scene (JSON or ASCII)"),
    "render": ("asciivla.cli_core:render_main", "render a scene to a PNG frame"),
    "encode": ("asciivla.cli_core:encode_main", "print the ASCII raster of any image file"),
    "demo": ("asciivla.demo:cli_main", "closed-loop episodes across the regimes, shown in the terminal"),
    "eval": ("asciivla.evaluate:cli_main", "closed-loop evaluation with the paper's metric suite"),
    "generate": ("asciivla.data:cli_main", "teacher rollouts -> versioned Parquet dataset (stage 0)"),
    "tokens": ("asciivla.tokens:cli_main", "prompt+completion token statistics of a dataset"),
    "train": ("asciivla.train:cli_main", "LoRA fine-tuning of an LLM/VLM on a dataset"),
    "serve": ("asciivla.serve:cli_main", "OpenAI-compatible /v1/chat/completions for a policy"),
    "dagger": ("asciivla.dagger:cli_main", "staged DAgger: rollouts, teacher relabels, training, eval"),
    "report": ("asciivla.report:cli_main", "self-contained HTML report of a run directory"),
    "replay": ("asciivla.report:replay_main", "GIF/MP4 replays of recorded episodes"),
    "play": ("asciivla.play:cli_main", "drive the gripper yourself (pygame window)"),
    "calibrate": ("asciivla.real.cli:calibrate_main", "checkerboard camera calibration -> JSON"),
    "perceive": ("asciivla.real.cli:perceive_main", "raw camera photo -> 96x54 raster (with debug stages)"),
    "deploy": ("asciivla.real.cli:deploy_main", "closed loop on a camera and a robot (sim, ROS 2, Flexiv)"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: asciivla <command> [options]   (asciivla <command> --help for its options)", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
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
    try:
        result = fn(rest)
    except BrokenPipeError:  # e.g. `asciivla demo | head`: the reader left, nothing is wrong
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"\nasciivla {name}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
