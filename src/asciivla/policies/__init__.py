"""Policies behind one batched interface: a list of observations in, a list of action strings out.

`load_policy(spec)` understands: "teacher", "rule" (the prompt-rule script, `acting.rule`), "random",
"random:SEED", "hf:RUN_OR_PATH", "openai:URL";
`resolve_policy` also "default" (the shipped controller when it is ready, else the teacher);
`worker_policy` keeps an `hf:` model loaded across the shard jobs of one worker process. The
`hf:` and `openai:` policies are imported only when asked for.
"""

from __future__ import annotations

import sys

from ..acting.policy import Observation, Policy, RandomPolicy, TeacherPolicy
from ..core.errors import InputError

__all__ = ["Observation", "Policy", "check_spec", "load_policy", "resolve_policy", "resolve_spec", "worker_policy"]


def check_spec(spec: str) -> None:
    """Refuse a policy spec that names no policy, or an `hf:` path that is missing, before anything loads."""
    if spec in ("teacher", "rule", "random"):
        return
    if spec.startswith("random:"):
        if not spec[7:].isdigit():
            raise InputError(f"policy {spec!r}: random:SEED takes a non-negative integer seed")
        return
    if spec.startswith("hf:") and spec[3:]:
        from ..inference.loading import check_model_ref

        try:
            check_model_ref(spec[3:])
        except InputError as e:
            raise InputError(f"policy {spec!r}: {e}") from None
        return
    if spec.startswith("openai:") and spec[7:].startswith(("http://", "https://")):
        return
    raise InputError(f"unknown policy {spec!r}: use teacher, rule, random, random:SEED, hf:RUN_OR_PATH or openai:http(s)://HOST:PORT")


def load_policy(spec: str, **kwargs) -> Policy:
    """Build a policy from its spec: teacher | rule | random | hf:RUN_OR_PATH | openai:URL."""
    check_spec(spec)
    if spec == "teacher":
        return TeacherPolicy()
    if spec == "rule":
        from ..acting.rule import RulePolicy

        return RulePolicy()
    if spec == "random" or spec.startswith("random:"):
        return RandomPolicy(int(spec.split(":", 1)[1]) if ":" in spec else 0)
    if spec.startswith("hf:"):
        from .hf import HFPolicy

        return HFPolicy(spec[3:], **kwargs)
    if spec.startswith("openai:"):
        from .openai_api import OpenAIPolicy

        return OpenAIPolicy(spec[7:], **kwargs)
    raise AssertionError(f"check_spec let {spec!r} through")


def resolve_spec(spec: str) -> str:
    """The spec "default" stands for: the shipped controller when it can run here and is good enough,
    else the A* teacher (saying why on stderr); any other spec as it is."""
    if spec == "default":
        from .shipped import default_policy

        spec, why = default_policy()
        if why:
            print(f"policy default: falling back to the A* teacher ({why})", file=sys.stderr)
    return spec


def resolve_policy(spec: str, **kwargs) -> tuple[str, Policy]:
    """(spec, policy) for a spec that may be "default" (`resolve_spec`)."""
    spec = resolve_spec(spec)
    return spec, load_policy(spec, **kwargs)


_LOADED: dict[tuple, Policy] = {}


def worker_policy(spec: str, **kwargs) -> Policy:
    """The policy for one shard job in a worker process (a Ray task). An `hf:` model is loaded once per
    process and kept, keyed by its spec and options: loading takes seconds to minutes, and a worker runs
    many shards of the same model (a new spec replaces the one kept, so a worker holds one model). Any
    other policy is built fresh for every shard, as the serial commands build theirs: an `openai:` client
    is cheap, and a seeded random learner restarts its stream."""
    if not spec.startswith("hf:"):
        return load_policy(spec, **kwargs)
    key = (spec, tuple(sorted(kwargs.items())))
    if key not in _LOADED:
        _LOADED.clear()
        _LOADED[key] = load_policy(spec, **kwargs)
    return _LOADED[key]
