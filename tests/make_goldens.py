"""Regenerate the golden rasters (only when the encoder changes on purpose): python tests/make_goldens.py"""

from pathlib import Path

from asciivla.core import ascii as A
from asciivla.core import render
from asciivla.core.scenes import generate_scene

GOLDEN = [(3, "simple"), (8, "complex"), (21, "blocked"), (34, "narrow"), (55, "undefined")]
DIR = Path(__file__).parent / "artifacts" / "golden"

if __name__ == "__main__":
    DIR.mkdir(parents=True, exist_ok=True)
    for seed, regime in GOLDEN:
        (DIR / f"{regime}_{seed}.txt").write_text(A.encode(render.render(generate_scene(seed, regime))) + "\n")
        print("wrote", regime, seed)
