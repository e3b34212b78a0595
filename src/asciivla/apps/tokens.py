"""`asciivla tokens`: prompt+completion token counts of a dataset under a model's chat template.

Each record is rendered exactly as training sees it and counted: profile `paper` (the default) as the
trainer engine does, the stored prompt messages plus the assistant completion through the chat template
with the project's chat settings (`loading.CHAT_KWARGS`); any other profile as the fast engine does, the
prompt rebuilt from the row's columns in that profile (`fast.prompt_text`) plus the action and end-of-turn; the command reports mean, p50, p99 and
max and fails when any record exceeds the context budget (the paper trains with 4096 tokens).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.cli_args import parse_args
from ..core.errors import InputError, require
from ..data.dataset import read_manifest, read_records

PAPER_MAX_LENGTH = 4096


@dataclass
class TokensConfig:
    """Prompt+completion token statistics of a dataset."""

    data: Path
    """dataset directory (from `asciivla generate`)"""
    tokenizer: str = "qwen3"
    """tokenizer: a short name (qwen3, smollm2-135m, tiny), a hub ID or a local path"""
    max_length: int = PAPER_MAX_LENGTH
    """context budget every record must fit (exit status 1 otherwise)"""
    limit: int = 0
    """count only the first N records (0: all)"""
    profile: str = "paper"
    """prompt profile to render, as training does: paper (the stored prompts) or any fast-engine profile"""

    def __post_init__(self):
        require(self.max_length >= 1, f"--max-length {self.max_length}: must be at least 1")
        require(self.limit >= 0, f"--limit {self.limit}: must be >= 0 (0 counts every record)")


def record_texts(data_dir: Path, limit: int = 0):
    """(prompt, completion) message lists of a dataset, in shard order, reading only those columns
    (after `data.verify`: a damaged shard is refused by name before any is read)."""
    for n, r in enumerate(read_records(data_dir, ["prompt", "completion"]), 1):
        yield r["prompt"], r["completion"]
        if limit and n >= limit:
            return


def token_lengths(data_dir: Path, tokenizer, limit: int = 0, batch: int = 512, profile: str = "paper") -> np.ndarray:
    """Token count of every record's full chat (prompt + completion) under `tokenizer`'s template, in
    `profile` (module docstring)."""
    from ..inference.loading import CHAT_KWARGS

    if profile != "paper":
        from ..training import fast

        history = read_manifest(data_dir)["history"]
        rows = fast.read_rows([data_dir])[:limit or None]
        texts = [fast.prompt_text(tokenizer, r["obs"], history, profile) + fast.completion_text(tokenizer, r["action"])
                 for r in rows]
        return np.asarray([len(x) for x in tokenizer(texts, add_special_tokens=False)["input_ids"]], np.int64)
    lengths: list[int] = []
    texts: list[str] = []

    def count():
        enc = tokenizer(texts, add_special_tokens=False)["input_ids"]
        lengths.extend(len(x) for x in enc)
        texts.clear()

    for prompt, completion in record_texts(data_dir, limit):
        texts.append(tokenizer.apply_chat_template(prompt + completion, tokenize=False, **CHAT_KWARGS))
        if len(texts) >= batch:
            count()
    if texts:
        count()
    return np.asarray(lengths, np.int64)


def summarize(lengths: np.ndarray, max_length: int = PAPER_MAX_LENGTH) -> dict:
    if len(lengths) == 0:
        raise ValueError("no records")
    return {
        "records": int(len(lengths)),
        "mean": float(lengths.mean()),
        "p50": float(np.percentile(lengths, 50)),
        "p99": float(np.percentile(lengths, 99)),
        "max": int(lengths.max()),
        "over_budget": int((lengths > max_length).sum()),
        "max_length": max_length,
    }


def cli_main(argv: list[str]) -> int:
    from ..inference.loading import load_tokenizer

    cfg = parse_args(TokensConfig, argv, "tokens")
    manifest = read_manifest(cfg.data)  # a missing or foreign dataset is refused before the tokenizer loads
    tok = load_tokenizer(cfg.tokenizer)
    from ..acting.prompts import check_profile

    try:
        check_profile(cfg.profile)
    except ValueError as e:
        raise InputError(str(e)) from None
    s = summarize(token_lengths(cfg.data, tok, cfg.limit, profile=cfg.profile), cfg.max_length)
    print(f"{cfg.data} (history {manifest['history']}, profile {cfg.profile}), tokenizer {cfg.tokenizer}: {s['records']} records, "
          f"prompt+completion tokens mean {s['mean']:.1f}  p50 {s['p50']:.0f}  p99 {s['p99']:.0f}  max {s['max']}")
    if manifest["config"].get("consequences"):
        rejected = [r["rejected"] for r in read_records(cfg.data, ["rejected"]) if r["rejected"] is not None]
        if rejected:
            n = np.asarray([len(x) for x in tok([x + (tok.eos_token or "") for x in rejected], add_special_tokens=False)["input_ids"]])
            print(f"rejected actions (--objective unlikelihood|dpo): {len(rejected)} rows, completion tokens mean "
                  f"{n.mean():.1f}, max {n.max()}")
    if s["over_budget"]:
        print(f"{s['over_budget']} records exceed {cfg.max_length} tokens")
        return 1
    print(f"all records fit {cfg.max_length} tokens")
    return 0
