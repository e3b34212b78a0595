"""Policies behind one batched interface: a list of observations in, a list of action strings out.

`load_policy(spec)` understands: "teacher", "random", "hf:RUN_OR_PATH", "openai:URL".
"""

from __future__ import annotations

from .base import Observation, Policy, load_policy

__all__ = ["Observation", "Policy", "load_policy"]
