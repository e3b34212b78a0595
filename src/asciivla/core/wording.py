"""Instruction language as data: many wordings of one plan, in families split like the seeds.

A scene's plan (`scene.Subgoal`s: visit a target, put an object on a target) is fixed by its seed; the
words that ask for it are not. `word_plan(plan, seed, wording)` writes the plan in one of three
languages:

- "templates": the project's own templates (`scenes.compose_instruction`), the scene's instruction as
  generated;
- "train": the training families below (and, one time in `TEMPLATE_SHARE`, the templates themselves;
  in one of the rest in `NONCE_SHARE`, made-up verbs and nouns), the only wordings that may enter
  training data;
- "held-out": the held-out families, for val and test only. Their verbs, nouns, colour phrases,
  connectors, orderings and fillers appear in no training family and in no template, so a score on them
  measures reading language the model has not seen.

A family is one way of saying one part of an instruction: a verb phrase for a visit or a placement (each
with its own argument order: "onto the green cross, drop the blue ball" names the target first), the
nouns for objects and targets, where the colour word goes ("the red ball", "the ball that is red"), how
clauses join and in which order they are said ("before you A, B" says the second clause first), and the
filler and politeness around them. Casing and final punctuation vary in both languages. Every wording is
a pure function of (plan, seed, wording): the same episode gets the same words on every machine.

The colour words stay "red", "green" and "blue" (any casing): they name what the raster shows.
"""

from __future__ import annotations

import re
import zlib
from functools import lru_cache

import numpy as np

from .scene import Subgoal

WORDINGS = ("templates", "train", "held-out")
TEMPLATE_SHARE = 0.3  # of "train" wordings that are the project's templates, so they are never forgotten

# ---- families --------------------------------------------------------------------------------------
# {t}: the target's noun phrase, {o}: the object's. Each list is one family's forms.

VISIT = {
    "train": (
        "go over to {t}", "drive the gripper to {t}", "travel to {t}", "proceed to {t}", "make your way to {t}",
        "stop at {t}", "approach {t}", "touch {t}", "get to {t}", "bring the gripper to {t}", "drive over to {t}",
        "go and touch {t}", "head over to {t}", "move the gripper onto {t}", "finish at {t}",
        "pass over {t}", "find {t} and go there", "reach over to {t}", "aim for {t} and stop there",
        "visit {t} with the gripper", "move the arm to {t}", "send the arm to {t}", "guide the gripper to {t}",
        "arrive at {t}", "wind up at {t}", "make for {t}", "hurry over to {t}", "zip over to {t}", "wait at {t}",
        "pause over {t}", "linger at {t}", "sit over {t}", "show up at {t}", "point the gripper at {t}",
        "put the gripper on {t}", "get the gripper over {t}", "run over to {t}", "glide to {t}",
        "{t} is where you stop", "your stop is {t}", "make a stop at {t}", "look in at {t}", "cruise to {t}",
    ),
    "held-out": (
        "swing by {t}", "hover above {t}", "pay {t} a call", "tap {t}", "check in at {t}", "roll up to {t}",
        "pop across to {t}", "station yourself above {t}", "settle on {t}", "steer toward {t} and halt there",
    ),
}
PLACE = {
    "train": (
        "put {o} on {t}", "set {o} down on {t}", "drop {o} onto {t}", "transfer {o} to {t}", "deliver {o} to {t}",
        "take {o} to {t}", "get {o} onto {t}", "grab {o} and leave it on {t}", "pick up {o} and drop it on {t}",
        "onto {t}, put {o}", "to {t}, bring {o}", "lift {o} and set it on {t}",
        "slide {o} onto {t}", "carry {o} to {t}", "move {o} onto {t}", "load {o} onto {t}",
        "make sure {t} gets {o}", "let {t} have {o}", "collect {o}, then leave it at {t}", "release {o} over {t}",
        "place {o} at {t}", "haul {o} to {t}",
        "bring {o} to {t}", "drag {o} to {t}", "leave {o} on {t}", "push {o} onto {t}", "give {t} {o}",
        "{o} goes on {t}", "{o} belongs on {t}", "{o} needs to go to {t}", "have {o} sit on {t}",
        "get {o} over to {t}", "take {o} and put it on {t}", "grab {o}, carry it to {t}", "at {t}, leave {o}",
        "over {t}, release {o}", "{t} needs {o}", "hand {o} over to {t}", "dump {o} on {t}", "ferry {o} to {t}",
        "lug {o} over to {t}", "nab {o} and leave it at {t}", "put down {o} on {t}", "into {t}, drop {o}",
        "pick {o} up and put it down on {t}", "toss {o} onto {t}", "seize {o}, then drop it on {t}",
    ),
    "held-out": (
        "stack {o} on {t}", "park {o} at {t}", "lay {o} on top of {t}", "position {o} above {t}",
        "relocate {o} to {t}", "plant {o} on {t}", "{t} should receive {o}", "fetch {o} and rest it on {t}",
        "on {t}, deposit {o}", "shift {o} across to {t}",
    ),
}
OBJECT_NOUNS = {
    "train": ("ball", "disk", "puck", "token", "piece", "item", "block", "cube", "orb", "ring", "thing",
              "object", "circle", "dot", "cylinder", "coin", "pebble", "stone", "blob", "nugget", "pellet",
              "gem", "widget", "bit", "cap", "pill", "button", "toy", "knob"),
    "held-out": ("chip", "counter", "sphere", "bead", "marble"),
}
TARGET_NOUNS = {
    "train": ("cross", "mark", "goal", "spot", "zone", "x", "goal marker", "target", "square", "area",
              "patch", "point", "tile", "x marker", "place", "base", "slot", "dock", "drop zone", "plate", "mat",
              "tray", "region", "cell", "box", "nest", "flag", "bay", "hub", "cross mark", "home"),
    "held-out": ("landing pad", "destination", "pad", "bullseye", "checkpoint"),
}
COLOURED = {  # where the colour word goes: {c} colour, {n} noun
    "train": ("the {c} {n}", "the {c}-coloured {n}", "that {c} {n}", "the {n} coloured {c}", "the {c}-ish {n}",
              "the {n} which is {c}", "a {c} {n}",
              "the {c}-colored {n}", "the {n} colored {c}", "the {n} painted {c}", "the {c}-toned {n}",
              "the {n} that's {c}", "this {c} {n}", "your {c} {n}", "the {c} coloured {n}"),
    "held-out": ("the {n} that is {c}", "the {n} in {c}", "the {c}-tinted {n}", "the {c}-hued {n}"),
}
# forward connectors: clause order as spoken
JOIN = {
    "train": (", and after that ", "; then ", ". Afterwards, ", ", subsequently ", ". Then ", " and next ",
              ", and once that is done ", "; after this, ",
              ", then ", "; next, ", ". After that, ", ", and afterwards ", ". Once done, ", " and, when done, ",
              ". Next up: ", "; once that's over, ", " - then ", ". Once you've done that, ", " and also ",
              ". Also, ", "; secondly, ", ", followed by this: "),
    "held-out": (", having finished that, ", ". When that is finished, ", " and later on ", ". With that complete, ",
                 "; later, ", ", following that, "),
}
# whole-instruction orderings; "{a}", "{b}": the first and the second clause of the plan
PAIR = {
    "train": ("first {a}, then {b}", "before you {b}, {a}", "{b}, but first {a}", "after you {a}, {b}",
              "{b}; before that, {a}", "{b}, though first {a}", "once you {a}, {b}", "{a} and only then {b}",
              "{a} before you {b}", "begin with this: {a}; finish with this: {b}", "{a} at first, {b} afterwards",
              "{b}, but before that {a}", "{a} first and {b} second", "{b} - do this before it: {a}"),
    "held-out": ("{b}, yet {a} beforehand", "start by doing this: {a}; end with this: {b}",
                 "prior to when you {b}, {a}", "{a} initially, {b} later"),
}
ORDINALS = {  # three or more clauses said with ordinals: (opening, middle, last)
    "train": (("First, ", ". Second, ", ". Lastly, "), ("To begin, ", ", then ", ", and finally "),
              ("Firstly, ", "; secondly, ", "; finally, "), ("Begin with: ", "; next: ", "; last: "),
              ("At first, ", ", after which ", ", and at last ")),
    "held-out": (("Step one: ", ". Step two: ", ". Closing step: "), ("Kick off by doing this: ", "; following on, ", "; to wrap up, ")),
}
OPENERS = {
    "train": ("", "", "Please ", "Kindly ", "Now ", "Robot, ", "Your task: ", "Could you ", "Hi, ", "Okay, ",
              "Alright, ", "Go ahead and ", "Task: ", "I need you to ", "I want you to ", "Would you ", "Do this: "),
    "held-out": ("", "Hey there, ", "I'd like you to ", "If you can, ", "Here's the job: ", "Be so good as to "),
}
CLOSERS = {
    "train": ("", "", "", " please", ", thanks", " when ready", " now", ", ok?", " - thanks a lot", ", if possible",
              " carefully", " quickly"),
    "held-out": ("", " - thank you!", ", cheers", " at your convenience"),
}


# Made-up words: in one training wording in `NONCE_SHARE` the verbs and nouns are pseudo-words
# ("blick the red dax"), so a model learns to find what a clause names by its colour and the scene's
# entity lists, not by the few verbs and nouns it has seen. They never spell a held-out word.
NONCE_SHARE = 0.25
NONCE_VISIT = ("{v} {t}", "{v} to {t}", "{v} over to {t}", "go {v} at {t}")
NONCE_PLACE = ("{v} {o} on {t}", "{v} {o} to {t}", "{v} {o} onto {t}", "onto {t}, {v} {o}", "{v} {o} and drop it at {t}")
_ONSETS = ("b", "bl", "d", "dr", "f", "fl", "g", "gr", "k", "kl", "m", "n", "p", "pr", "s", "sn", "t", "tr", "v",
           "w", "z", "sk", "st", "j", "h")
_VOWELS = ("a", "e", "i", "o", "u", "oo", "ee", "ai")
_CODAS = ("", "", "b", "d", "g", "k", "m", "n", "p", "rp", "x", "sh", "ck", "nt")


def nonce_word(rng: np.random.Generator) -> str:
    """A pronounceable made-up word (one or two syllables) that is no held-out, colour or template word."""
    banned = _banned_nonce()
    while True:
        word = "".join(_pick(rng, _ONSETS) + _pick(rng, _VOWELS) for _ in range(int(rng.integers(1, 3))))
        word += _pick(rng, _CODAS)
        if len(word) >= 3 and word not in banned:
            return word


@lru_cache(maxsize=1)
def _banned_nonce() -> frozenset[str]:
    return frozenset(family_words("held-out") | family_words("templates") | set(COLOUR_WORDS) | FUNCTION_WORDS
                     | {"x", "go", "drop"})


def check_wording(wording: str) -> str:
    if wording not in WORDINGS:
        raise ValueError(f"wording must be one of {', '.join(WORDINGS)}, got {wording!r}")
    return wording


def _rng(plan: tuple[Subgoal, ...], seed: int, wording: str, variant: int = 0) -> np.random.Generator:
    key = zlib.crc32(f"{wording}|{plan}".encode())  # stable across processes (str hash is salted)
    return np.random.default_rng([int(seed) % (2**32), key] + ([int(variant)] if variant else []))


def _pick(rng: np.random.Generator, forms):
    return forms[int(rng.integers(len(forms)))]


def _phrase(rng, fam: str, colour: str, nouns: dict) -> str:
    return _pick(rng, COLOURED[fam]).format(c=colour, n=_pick(rng, nouns[fam]))


def _nonce_phrase(rng, colour: str, nouns: tuple[str, ...], made_up: bool = True) -> str:
    noun = nonce_word(rng) if made_up and rng.random() < 0.6 else _pick(rng, nouns)
    return _pick(rng, COLOURED["train"]).format(c=colour, n=noun)


def _clause(rng, fam: str, goal: Subgoal, nonce: bool = False) -> str:
    if nonce:  # a made-up verb and (mostly) made-up nouns: only the colours say what is meant
        nouns = goal.obj != goal.target  # an object and a target of one colour: their nouns tell them apart
        t = _nonce_phrase(rng, goal.target, TARGET_NOUNS["train"], nouns)
        if goal.kind == "visit":
            return _pick(rng, NONCE_VISIT).format(v=nonce_word(rng), t=t)
        o = _nonce_phrase(rng, goal.obj, OBJECT_NOUNS["train"], nouns)
        return _pick(rng, NONCE_PLACE).format(v=nonce_word(rng), o=o, t=t)
    t = _phrase(rng, fam, goal.target, TARGET_NOUNS)
    if goal.kind == "visit":
        return _pick(rng, VISIT[fam]).format(t=t)
    return _pick(rng, PLACE[fam]).format(o=_phrase(rng, fam, goal.obj, OBJECT_NOUNS), t=t)


def _case(rng, text: str) -> str:
    style = int(rng.integers(10))
    if style == 0:
        return text.lower()
    if style == 1:
        return text.upper()
    return text[0].upper() + text[1:]


def compose(plan: tuple[Subgoal, ...], rng: np.random.Generator, fam: str) -> str:
    """One wording of `plan` from the families of `fam` ("train" or "held-out")."""
    nonce = fam == "train" and rng.random() < NONCE_SHARE
    clauses = [_clause(rng, fam, g, nonce and rng.random() < 0.8) for g in plan]
    n, form = len(clauses), rng.random()
    if n == 2 and form < 0.45:
        body = _pick(rng, PAIR[fam]).format(a=clauses[0], b=clauses[1])
    elif n >= 3 and form < 0.35:
        first, middle, last = _pick(rng, ORDINALS[fam])
        body = first + clauses[0] + "".join(middle + c for c in clauses[1:-1]) + last + clauses[-1]
    elif n >= 3 and form < 0.55:  # "A. Before you C, B": the last two clauses said in reverse
        body = clauses[0] + _pick(rng, JOIN[fam]) + _pick(rng, PAIR[fam]).format(a=clauses[1], b=clauses[2])
    else:
        body = clauses[0] + "".join(_pick(rng, JOIN[fam]) + c for c in clauses[1:])
    opener = _pick(rng, OPENERS[fam])
    text = opener + (body[0].lower() + body[1:] if opener else body) + _pick(rng, CLOSERS[fam])
    end = _pick(rng, (".", ".", "!", ""))
    return _case(rng, text) + ("" if text[-1] in ".!?" else end)


def word_plan(plan: tuple[Subgoal, ...], seed: int, wording: str, template: str | None = None,
              variant: int = 0) -> str:
    """The instruction for `plan` in `wording` (see the module docstring); `template` is the scene's own
    templated instruction, returned for "templates" (and for "train" one time in `TEMPLATE_SHARE`).
    `variant` > 0 draws another wording of the same plan and family set (the training data's
    re-wording: `train --reword`); 0 is the seed's own wording, the one every eval uses."""
    check_wording(wording)
    if wording == "templates":
        if template is None:
            raise ValueError("the templates wording is the scene's own instruction: pass template")
        return template
    if variant and wording != "train":
        raise ValueError("only training wordings are drawn again (variant > 0): held-out words stay out of training data")
    rng = _rng(plan, seed, wording, variant)
    if wording == "train" and template is not None and rng.random() < TEMPLATE_SHARE:
        return template
    return compose(plan, rng, "train" if wording == "train" else "held-out")


def reword(scene, wording: str, variant: int = 0):
    """`scene` with its instruction in `wording` (the same scene for "templates"); `variant` as in
    `word_plan`."""
    from dataclasses import replace

    if check_wording(wording) == "templates":
        return scene
    return replace(scene, instruction=word_plan(scene.plan, scene.seed, wording, scene.instruction, variant))


# words that carry no verb, noun or connector of their own (shared by every family)
FUNCTION_WORDS = frozenset("the a an to on at it and you your of that is this by for there when if can i'd like "
                           "with up in top".split())


def family_words(fam: str) -> set[str]:
    """The content words (not `FUNCTION_WORDS`) the family set `fam` ("templates", "train" or
    "held-out") uses outside the braces: the test that held-out wording shares no verb, noun, colour
    phrase or connector with training data compares these sets."""
    from . import scenes

    if fam == "templates":
        forms = [*scenes.VISIT_TEMPLATES, *scenes.PLACE_TEMPLATES, *scenes.CONNECTORS]
    else:
        forms = []
        for table in (VISIT, PLACE, OBJECT_NOUNS, TARGET_NOUNS, COLOURED, JOIN, PAIR, OPENERS, CLOSERS):
            forms.extend(table[fam])
        for triple in ORDINALS[fam]:
            forms.extend(triple)
    words = {w for f in forms for w in re.findall(r"[a-z']+", re.sub(r"\{\w+\}", " ", f.lower()))}
    return words - FUNCTION_WORDS


# ---- the project's template grammar ----------------------------------------------------------------
# What a script can read of an instruction: the templates' five connectors split the clauses, and a clause
# naming two colours is a placement (object first), one colour a visit. The prompt-rule policy
# (`acting.rule`) reads instructions this way; no prompt line of the default profile does.

COLOUR_WORDS = ("red", "green", "blue")
TEMPLATE_CONNECTORS = re.compile(r", and then |, then |\. next, |, after that | and then ")
_COLOUR = re.compile(r"\b(" + "|".join(COLOUR_WORDS) + r")\b")


@lru_cache(maxsize=4096)
def template_clauses(instruction: str) -> tuple[tuple[str, str | None, str], ...] | None:
    """The instruction's clauses in order by the template grammar, each (kind, object colour, target
    colour): "visit" when the clause names one colour, "place" (object first) when it names two; None when
    a clause names none or more than two (an instruction this grammar does not read)."""
    text = instruction.strip().rstrip(".!").lower()
    out = []
    for part in TEMPLATE_CONNECTORS.split(text):
        colours = _COLOUR.findall(part)
        if len(colours) == 1:
            out.append(("visit", None, colours[0]))
        elif len(colours) == 2:
            out.append(("place", colours[0], colours[1]))
        else:
            return None
    return tuple(out)


# ---- what an instruction may be --------------------------------------------------------------------
INSTRUCTION_MAX_CHARS = 600  # the prompt's room for the instruction: ~150 SmolLM2 tokens; generated wordings stay under 300


def check_instruction(text: str) -> str:
    """`text` stripped, or an `InputError` naming why it is refused: empty, or past the prompt's room
    (`INSTRUCTION_MAX_CHARS`). One that names nothing the scene holds is not refused here: answering it
    with UNREACHABLE(UNDEFINED) is the controller's job."""
    from .errors import InputError

    text = (text or "").strip()
    if not text:
        raise InputError("the instruction is empty: say what to do, e.g. \"put the red ball on the blue cross\"")
    if len(text) > INSTRUCTION_MAX_CHARS:
        raise InputError(f"the instruction is {len(text)} characters, past the prompt's room for one "
                         f"({INSTRUCTION_MAX_CHARS}): say it shorter")
    return text
