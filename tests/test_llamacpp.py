"""The llama.cpp decoder: the GGUF export puts every weight where llama.cpp reads it, and decoding
returns the greedy tokens of the fp32 Hugging Face modules.

The export is checked without llama.cpp: the package's own GGUF read back in Hugging Face layout must
equal what transformers loaded from it (so the q/k row order is right), and an F32 export of a merged
controller must read back bit for bit. With llama-cpp-python installed (the `llamacpp` extra), the
shipped controller decoded by llama.cpp from an F32 export is compared with the HF modules on real
prompts of every regime, one at a time and batched, with and without drafts: equal, or parted at a
measured fp32 near-tie (llama.cpp sums in its own order, another order for another batch shape).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
np = pytest.importorskip("numpy")
torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("gguf")

from ties import LLAMA_CPP_MARGIN as FP32_TIE  # noqa: E402
from ties import assert_mostly_same_episodes, first_parting_margin

from asciivla.core.errors import InputError  # noqa: E402
from asciivla.inference import llamacpp, loading  # noqa: E402

pytestmark = pytest.mark.smollm2
SHIPPED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models", "smollm2-135m-ascii")
LLAMA_CPP_MISSING = "llama-cpp-python is not installed (pip install 'asciivla[llamacpp]')"


def test_hf_names_cover_the_llama_layout():
    assert llamacpp.hf_name("blk.3.attn_q.weight") == "model.layers.3.self_attn.q_proj.weight"
    assert llamacpp.hf_name("blk.29.ffn_down.weight") == "model.layers.29.mlp.down_proj.weight"
    assert llamacpp.hf_name("output_norm.weight") == "model.norm.weight"
    with pytest.raises(KeyError):
        llamacpp.hf_name("blk.0.attn_qkv.weight")


def test_rope_permute_interleaves_each_head_and_is_inverted_on_read():
    w = np.arange(2 * 8 * 3, dtype=np.float32).reshape(16, 3)  # 2 heads of 8 rows
    p = llamacpp.rope_permute(w, 2)
    # head 0: rows 0..3 are the first halves, 4..7 the second; llama.cpp wants them paired 0,4,1,5,...
    assert p[:8, 0].tolist() == w[[0, 4, 1, 5, 2, 6, 3, 7], 0].tolist()
    assert p[8:, 0].tolist() == w[[8, 12, 9, 13, 10, 14, 11, 15], 0].tolist()


@pytest.fixture(scope="module")
def shipped():
    from peft import PeftModel
    from transformers import AutoModelForCausalLM

    tok_path = SHIPPED
    base = AutoModelForCausalLM.from_pretrained(loading.resolve_model("smollm2-135m"), dtype=torch.float32)
    model = PeftModel.from_pretrained(base, SHIPPED).merge_and_unload().eval()
    from transformers import AutoTokenizer

    return model, AutoTokenizer.from_pretrained(tok_path)


def test_the_packages_gguf_reads_back_as_transformers_loaded_it():
    """Un-permuting q/k on read must give exactly the weights transformers made of the same file."""
    from transformers import AutoModelForCausalLM

    want = AutoModelForCausalLM.from_pretrained(loading.resolve_model("smollm2-135m"), dtype=torch.float32).state_dict()
    got = llamacpp.dequantized(loading.smollm2_gguf())
    assert len(got) == 272
    differ = [k for k, v in got.items() if not np.array_equal(v, want[k].numpy())]
    assert differ == []


def test_f32_export_is_exact_and_q8_export_is_close(shipped, tmp_path):
    model, _ = shipped
    sd = model.state_dict()
    f32 = llamacpp.export_gguf(sd, loading.smollm2_gguf(), tmp_path / "m.f32.gguf", "F32")
    back = llamacpp.dequantized(f32)
    assert [k for k, v in back.items() if not np.array_equal(v, sd[k].numpy())] == []
    q8 = llamacpp.dequantized(llamacpp.export_gguf(sd, loading.smollm2_gguf(), tmp_path / "m.q8.gguf", "Q8_0"))
    for k, v in q8.items():
        w = sd[k].numpy()
        if w.ndim == 2:  # per block of 32: half a step of its scale d = max |w| / 127, plus d's fp16 rounding
            d = np.abs(w.reshape(w.shape[0], -1, 32)).max(-1, keepdims=True) / 127
            assert (np.abs(v - w).reshape(d.shape[0], -1, 32) <= d * (0.5 + 127 * 2.0 ** -11) + 1e-7).all(), k
        else:
            assert np.array_equal(v, w), k
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.f32.gguf", "m.q8.gguf"]


def test_export_refuses_a_model_that_does_not_fit(shipped, tmp_path):
    model, _ = shipped
    sd = dict(model.state_dict())
    sd["model.norm.weight"] = sd["model.norm.weight"][:10]
    with pytest.raises(InputError, match="shape"):
        llamacpp.export_gguf(sd, loading.smollm2_gguf(), tmp_path / "bad.gguf", "F32")
    with pytest.raises(InputError, match="GGUF type"):
        llamacpp.export_gguf(sd, loading.smollm2_gguf(), tmp_path / "bad.gguf", "Q2_K")
    assert list(tmp_path.iterdir()) == []  # no half-written file left behind


def _prompts(tok, steps: int = 3):
    """The first steps of a teacher episode of each regime (test-split seeds), in episode order."""
    from asciivla.acting.policy import TeacherPolicy
    from asciivla.acting.rollout import EpisodeSpec, run_episodes
    from asciivla.core.splits import split_seed
    from asciivla.training import fast as ft

    specs = [EpisodeSpec(r, split_seed("test", 720_000_000 + k))
             for k, r in enumerate(("simple", "complex", "blocked", "narrow", "undefined", "simple"))]
    texts = []
    for log in run_episodes(TeacherPolicy(), specs, batch_size=len(specs)):
        texts += [ft.prompt_text(tok, ob, "actions", "slots-facts") for ob in list(log.observations())[:steps]]
    return texts


@pytest.fixture(scope="module")
def decoded(shipped, tmp_path_factory):
    pytest.importorskip("llama_cpp", reason=LLAMA_CPP_MISSING)
    from asciivla.inference.drafts import DSLDraft
    from asciivla.inference.greedy import greedy_ids

    model, tok = shipped
    path = llamacpp.export_gguf(model.state_dict(), loading.smollm2_gguf(),
                                tmp_path_factory.mktemp("gguf") / "shipped.f32.gguf", "F32")
    texts = _prompts(tok)
    enc = [tok(t, add_special_tokens=False)["input_ids"] for t in texts]
    eos = [2]
    kw = dict(max_new_tokens=16, eos_ids=eos, pad_id=tok.pad_token_id)
    ref = greedy_ids(model, enc, **kw)
    dec = llamacpp.LlamaCppDecoder(path, threads=torch.get_num_threads(), slots=4)
    drafts = [DSLDraft(tok, t) for t in texts]
    runs = {"alone": [dec.greedy_ids([e], **kw)[0] for e in enc]}
    runs["alone: prompt tokens asked, fed"] = list(dec.prefilled)
    runs.update({
        "alone+drafts": [dec.greedy_ids([e], **kw, drafts=[d])[0] for e, d in zip(enc, drafts)],
        "batched+drafts": dec.greedy_ids(enc, **kw, drafts=drafts),
    })
    return model, enc, ref, runs, dec


@pytest.mark.parametrize("run", ["alone", "alone+drafts", "batched+drafts"])
def test_llama_cpp_gives_the_fp32_greedy_tokens(decoded, run):
    model, enc, ref, runs, _ = decoded
    assert any(len(r) > 3 for r in ref)
    got = runs[run]
    for p, a, b in zip(enc, ref, got):
        if a != b:
            margin = abs(first_parting_margin(model, p, a, b))
            assert margin < FP32_TIE, f"{run}: parted from fp32 at a margin of {margin:.3f}"
    assert sum(a == b for a, b in zip(ref, got)) >= len(ref) - 1


def test_the_prefix_cache_reuses_an_episodes_steps(decoded, shipped):
    """One prompt at a time, an episode's step after the first feeds only what follows the prefix it
    shares with the step before (the chat template, the instruction, the earlier actions)."""
    _, enc, _, runs, _ = decoded
    asked, fed = runs["alone: prompt tokens asked, fed"]
    assert asked == sum(len(e) for e in enc)
    shared = [next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
              for a, b in zip(enc, enc[1:])]
    assert fed <= asked - sum(shared) + len(enc)  # every shared prefix reused (less one token a prompt)
    assert fed < 0.8 * asked


def test_a_prompt_longer_than_a_slot_grows_the_context(decoded):
    model, enc, ref, runs, dec = decoded
    before = dec.ctx_per_slot
    dec.greedy_ids([(enc[0] * 8)[: before + 10]], max_new_tokens=2, eos_ids=[2])
    assert dec.ctx_per_slot > before
    assert dec.greedy_ids([enc[0]], max_new_tokens=16, eos_ids=[2]) == runs["alone"][:1]


def test_llama_cpp_missing_is_one_clear_error(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_llama_cpp(name, *a, **k):
        if name == "llama_cpp" or name.startswith("llama_cpp."):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_llama_cpp)
    assert not llamacpp.available()
    with pytest.raises(InputError, match="llamacpp"):
        llamacpp.LlamaCppDecoder("/nonexistent.gguf")


def test_hf_policy_keeps_the_lean_decoder_for_a_model_without_a_gguf(monkeypatch, tmp_path):
    """A model not converted from a GGUF file (here the tiny Llama preset) cannot be exported: the
    policy decodes with the lean decoder, and refuses in one line where llama.cpp was asked for."""
    from asciivla.policies.hf import HFPolicy

    monkeypatch.setenv("ASCIIVLA_CACHE", str(tmp_path))
    monkeypatch.delenv("ASCIIVLA_DTYPE", raising=False)
    monkeypatch.setenv("ASCIIVLA_ENGINE", "auto")
    path = loading.resolve_model("tiny-llama")
    assert loading.source_gguf(path) is None
    pol = HFPolicy(str(path), device="cpu", dtype="fp32")
    assert pol.engine == "lean"
    if llamacpp.available():
        monkeypatch.setenv("ASCIIVLA_ENGINE", "llama.cpp")
        with pytest.raises(InputError, match="cannot be exported"):
            HFPolicy(str(path), device="cpu", dtype="fp32")


def test_the_gguf_cache_keeps_the_most_recently_used_exports(tmp_path):
    """Every increment exports a new GGUF (150-550 MB): the cache keeps the newest few, never the one
    in use, and ignores what is not a finished GGUF (an export's .tmp file)."""
    files = []
    for i in range(5):
        f = tmp_path / f"{i}.f32.gguf"
        f.write_bytes(b"x")
        os.utime(f, (1000 + i, 1000 + i))
        files.append(f)
    (tmp_path / "5.f32.gguf.123.tmp").write_bytes(b"x")
    os.utime(files[0], (2000, 2000))  # the oldest export, used again just now
    gone = llamacpp.prune_gguf_cache(tmp_path, 2, keep=files[1])
    assert sorted(p.name for p in gone) == ["2.f32.gguf", "3.f32.gguf"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0.f32.gguf", "1.f32.gguf", "4.f32.gguf", "5.f32.gguf.123.tmp"]


@pytest.mark.slow
def test_the_shipped_default_on_llama_cpps_own_server_gives_the_in_process_episodes(shipped, tmp_path):
    """What a user of llama.cpp's OpenAI server gets (docs/serving.md): the shipped controller's merged
    GGUF served by `python -m llama_cpp.server`, driven by `asciivla eval --policy openai:URL --model
    asciivla --profile P`, ends the same episodes as `asciivla eval --policy default` on the same seeds
    (llama.cpp and the lean decoder sum in their own orders: at least 90 % of them, not all)."""
    import json
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    pytest.importorskip("llama_cpp", reason=LLAMA_CPP_MISSING)
    pytest.importorskip("llama_cpp.server.app", reason="llama-cpp-python's server extra is not installed "
                                                       "(pip install 'llama-cpp-python[server]')")
    from asciivla import cli
    from asciivla.policies.shipped import default_policy

    spec, why = default_policy()
    assert why is None, why
    profile = json.loads((Path(SHIPPED) / "meta.json").read_text())["profile"]
    model, _ = shipped
    gguf = llamacpp.export_gguf(model.state_dict(), loading.smollm2_gguf(), tmp_path / "shipped.f32.gguf", "F32")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    log = open(tmp_path / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "llama_cpp.server", "--model", str(gguf), "--model_alias", "asciivla",
                             "--n_ctx", "4096", "--port", str(port), "--n_threads", str(torch.get_num_threads())],
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        for _ in range(240):
            try:
                with urllib.request.urlopen(url + "/v1/models", timeout=2) as r:
                    listed = [m["id"] for m in json.loads(r.read())["data"]]
                break
            except OSError:
                assert proc.poll() is None, (tmp_path / "server.log").read_text()[-2000:]
                time.sleep(0.5)
        else:
            raise AssertionError("llama.cpp's server did not answer in 120 s")
        assert listed == ["asciivla"]
        common = ["--episodes-per-regime", "2", "--split", "val", "--batch-size", "10"]
        assert cli.main(["eval", "--policy", f"openai:{url}", "--model", "asciivla", "--profile", profile, *common,
                         "--out", str(tmp_path / "served")]) == 0
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
    assert cli.main(["eval", "--policy", "default", *common, "--out", str(tmp_path / "local")]) == 0

    assert_mostly_same_episodes(tmp_path / "served", tmp_path / "local", 10, 9)
