"""Model/tokenizer resolution: qwen3 vocabulary offline, tiny presets, the embedded smollm2 GGUF."""

from __future__ import annotations

import os
import time

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
pytest.importorskip("transformers")

from test_train import cache  # noqa: E402,F401

from asciivla.acting import prompts
from asciivla.core import render  # noqa: E402
from asciivla.core.scenes import generate_scene  # noqa: E402
from asciivla.inference import loading


def _prompt():
    s = generate_scene(0, "simple")
    return prompts.messages(s.instruction, render.encode_scene(s), "actions", ("MOVE(10,20)",))


def test_qwen3_tokenizer_offline(cache):
    tok = loading.load_tokenizer("qwen3")
    assert len(tok) == 151669
    assert tok("hello world")["input_ids"] == [14990, 1879]
    assert tok.convert_tokens_to_ids(["<|im_start|>", "<|im_end|>", "</think>"]) == [151644, 151645, 151668]
    assert tok.tokenize("MOVE(123,45)") == ["MOVE", "(", "1", "2", "3", ",", "4", "5", ")"]
    assert tok("MOVE(123,45)")["input_ids"] == [29116, 7, 16, 17, 18, 11, 19, 20, 8]
    assert tok.tokenize("GRIP(PICK)") == ["GR", "IP", "(P", "ICK", ")"]  # Qwen's pattern: "(" joins the letters
    assert all(tok.tokenize(f"MOVE({n},{n})")[2:-1] == [*str(n), ",", *str(n)] for n in (7, 45, 107, 191))  # a digit a token
    text = tok.apply_chat_template(_prompt(), tokenize=False, add_generation_prompt=True)
    assert text.startswith("<|im_start|>system\n") and text.endswith("<|im_start|>assistant\n")
    assert 300 < len(tok(text)["input_ids"]) < 1500
    assert tok.decode(tok(text)["input_ids"]) == text


def test_tiny_tokenizer_and_presets(cache):
    tok = loading.load_tokenizer("tiny")
    assert len(tok) == 2048 and tok.eos_token == "<|im_end|>" and tok.pad_token == "<|endoftext|>"
    assert len(tok("MOVE(191,107)")["input_ids"]) <= 8
    text = tok.apply_chat_template(_prompt(), tokenize=False, add_generation_prompt=True)
    assert tok.decode(tok(text, add_special_tokens=False)["input_ids"]) == text
    from transformers import AutoConfig

    for preset, kind in (("tiny-qwen3", "qwen3"), ("tiny-llama", "llama"), ("tiny-qwen2-vl", "qwen2_vl")):
        cfg = AutoConfig.from_pretrained(loading.resolve_model(preset))
        assert cfg.model_type == kind
    assert loading.is_vision_model(loading.resolve_model("tiny-qwen2-vl"))
    assert not loading.is_vision_model(loading.resolve_model("tiny-qwen3"))
    assert loading.resolve_model("Qwen/Qwen3-0.6B") == "Qwen/Qwen3-0.6B"  # hub IDs pass through


def test_vision_messages_replace_the_raster():
    msgs = prompts.vision_messages(_prompt())
    assert msgs[0]["content"] == prompts.SYSTEM_PROMPT_VISION  # the VLM is told about an image, not a raster
    text, image = msgs[1]["content"]
    assert image == {"type": "image"} and text["text"].endswith("Image:") and "#" not in text["text"].split("actions:")[-1]


@pytest.mark.slow
@pytest.mark.smollm2
def test_smollm2_loads_offline_and_is_cached():
    import json
    from pathlib import Path

    from transformers import AutoModelForCausalLM

    path = loading.resolve_model("smollm2-135m")  # converts on the first run, then reuses
    t0 = time.perf_counter()
    assert loading.resolve_model("smollm2-135m") == path and time.perf_counter() - t0 < 1.0
    gguf = loading.smollm2_gguf()  # the cache says which GGUF it was converted from
    assert json.loads((Path(path) / "asciivla_source.json").read_text()) == {"gguf": str(gguf), "size": gguf.stat().st_size}
    model = AutoModelForCausalLM.from_pretrained(path)
    assert model.config.model_type == "llama" and model.config.num_hidden_layers == 30
    assert 130e6 < sum(p.numel() for p in model.parameters()) < 140e6
    tok = loading.load_tokenizer("smollm2-135m")
    assert tok.eos_token == "<|im_end|>"
    import torch

    ids = tok("The capital of France is Paris. The capital of Germany is Berlin.", return_tensors="pt")["input_ids"]
    with torch.no_grad():
        nll = float(model(ids, labels=ids).loss)
    assert nll < 4.0, nll  # the dequantized weights still model English (uniform would be ~10.8 nats)
    enc = tok.apply_chat_template([{"role": "user", "content": "What is the capital of France?"}],
                                  add_generation_prompt=True, return_tensors="pt", return_dict=True)
    assert tok.decode(enc["input_ids"][0]).endswith("<|im_end|>\n<|im_start|>assistant\n")
    out = model.generate(**enc, max_new_tokens=16, do_sample=False)[0, enc["input_ids"].shape[1]:]
    # the chat model answers, and stops by itself at its end-of-turn token (the converted generation config)
    assert "Paris" in tok.decode(out, skip_special_tokens=True) and int(out[-1]) == tok.eos_token_id, tok.decode(out)


def test_vision_prompt_describes_the_image():
    from asciivla.acting import prompts

    msgs = prompts.vision_messages(prompts.messages("Visit the red target.", "R" * 10, "actions"))
    assert msgs[0]["content"] == prompts.SYSTEM_PROMPT_VISION and "ASCII" not in msgs[0]["content"]
    assert msgs[1]["content"][-1] == {"type": "image"}
