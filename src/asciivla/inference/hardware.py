"""What this machine has, and the one rule that picks dtype and decoder from it: `capability()`.

The CPU's model and vector/matrix extensions (AVX2, AVX-512, AVX512-BF16, AMX, VNNI; NEON/bf16 on
ARM), torch's kernel level, threads, and from them the dtype (`torch_dtype`) and the text decoder
(lean, llama.cpp or the Hugging Face modules). Training, inference, serving, the benchmarks and the
demo all ask it; `keep_freed_memory` is the allocator setting the CPU training engine uses.
`train_device` and `train_precision` are the trainer engine's half of the rule (CUDA or not; bf16,
fp16 with loss scaling, or fp32). torch is imported inside the functions.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import InputError

_ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8",
              "asimd", "bf16", "sve")  # x86 /proc/cpuinfo "flags"; ARM "Features" (asimd = NEON, bf16, sve)
# ONEDNN_MAX_CPU_ISA values under which oneDNN keeps its bf16 kernels (anything else caps them off)
_ONEDNN_BF16 = ("avx512_core_bf16", "avx512_core_amx", "avx10_1_512_amx", "avx512_core_amx_fp16",
                "avx10_1_512_amx_fp16", "all", "default")


def _cpuinfo() -> tuple[str, tuple[str, ...]]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown CPU", ()
    name, flags = "unknown CPU", set()
    for ln in text.splitlines():
        key, _, val = ln.partition(":")
        key = key.strip().lower()
        if key in ("model name", "hardware") and name == "unknown CPU":
            name = " ".join(val.split())
        elif key in ("flags", "features") and not flags:
            flags = set(val.split())
    return name, tuple(f for f in _ISA_FLAGS if f in flags)


def cpu_has_bf16() -> bool:
    """True on a CPU with bf16 matrix units (AMX-BF16, AVX512-BF16, ARM bf16) that torch may use here:
    bf16 matmuls run 3-9x fp32 there, and 3-5x SLOWER than fp32 where they are emulated."""
    return capability().bf16_units


@dataclass(frozen=True)
class Capability:
    """What this machine has, and what asciivla runs on it (`capability()`)."""

    device: str  # "cpu" or "cuda"
    cpu: str  # the CPU's model name
    isa: tuple[str, ...]  # the vector / matrix extensions present (of `_ISA_FLAGS`)
    aten: str  # the kernels torch dispatches to (`ATEN_CPU_CAPABILITY` caps it)
    threads: int
    bf16_units: bool  # bf16 matrix units that torch's kernels are allowed to use here
    dtype: str  # "bf16" or "fp32": what training and inference load the base model in
    decoder: str  # the inference path for a merged Llama-family text model
    why: str
    int8: bool = False  # the CPU decoder's layer matrices in int8 (smoothed, fbgemm): CPUs without bf16 units
    engine: str = "lean"  # "hf" (CUDA), "lean" (asciivla.inference.lean) or "llama.cpp" (asciivla.inference.llamacpp)
    gguf: str = "F32"  # the weights llama.cpp reads where engine is llama.cpp
    why_engine: str = "auto"  # "auto" (picked from the CPU) or "ASCIIVLA_ENGINE" (asked for)
    fp16_rows: int = 0  # the lean decoder's products over at most this many tokens on fp16 weight copies (0: none)
    # (the lean decoder's setting whatever the engine: HFPolicy falls back to it where llama.cpp cannot run a model)

    def line(self) -> str:
        isa = "/".join(self.isa) or "no SIMD flags read"
        return (f"{self.cpu} [{isa}; torch kernels {self.aten}; {self.threads} threads] -> {self.dtype}, "
                f"{self.decoder} ({self.why})")

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def capability(device: str | None = None) -> Capability:
    """Probe the CPU (and CUDA) and pick the dtype and decoder from what is there.

    - CUDA: bf16 where the GPU supports it, the Hugging Face modules.
    - CPU with bf16 units (AMX-BF16 / AVX512-BF16 / ARM bf16), not capped by `ATEN_CPU_CAPABILITY`
      below AVX-512 or by `ONEDNN_MAX_CPU_ISA` below AVX512_CORE_BF16: bf16.
    - any other CPU (AVX2 laptops and servers, AMD Zen 1-3, AVX-512 without BF16): fp32, since
      emulated bf16 matmuls are several times slower than fp32 ones.
    On the CPU the decoder is `asciivla.inference.lean` with its prefix cache and drafted tokens.
    `ASCIIVLA_ENGINE=llama.cpp` runs llama.cpp on a GGUF export of the merged model instead
    (`asciivla.inference.llamacpp`, the `llamacpp` extra; `ASCIIVLA_GGUF=F32|F16|Q8_0` the weights it
    reads). It used to be the pick on x86 CPUs with AVX2 but no AVX-512 (on the 2-core Zen 1 EPYC 0.61 s
    per decision against 0.88 for the fp32 lean decoder, 2026-12-18); with fp16 weight copies the lean
    decoder is faster there: with the AVX2 path emulated on a Zen 4 EPYC and llama.cpp built for AVX2
    only, three interleaved pairs, 0.329-0.368 s per decision against 0.405-0.564 (F32 GGUF) and
    0.344-0.392 (F16), batched 2.59-3.21 decisions/s against 2.23-2.39 (docs/training.md, "fp16 weight copies").
    Where the dtype is fp32 (no bf16 units) on x86 with torch's fbgemm, the lean decoder multiplies by
    fp16 copies of the weights (`fp16_rows`: fbgemm's fp16 GEMM, fp32 activations and accumulation, half
    the bytes of fp32): with the AVX2 path emulated on a Zen 4 EPYC, a decision 0.59 -> 0.36 s, the same
    answers as fp32 up to near-ties (docs/training.md, "fp16 weight copies"); on the bf16 path it made no difference
    there, so bf16 models keep their bf16 products.
    `ASCIIVLA_DTYPE=fp32|fp16|bf16|int8` overrides the pick (fp32: exact fp32 weights throughout, e.g. to
    time the fp32 path on an AMX machine; fp16: fp32 with the fp16 weight copies where it would not be
    picked; int8: fp32 weights with int8 layers in the lean decoder and the float decoder as referee
    at near-ties, `lean.RefereedInt8`, where torch has fbgemm). int8 is not picked by itself: on the
    2-core Skylake Xeon it kept too few fp32 answers alone (96.5 %) and was slower than fp32 with the
    referee (docs/training.md, "int8 in the product path").
    """
    import torch

    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    name, isa = _cpuinfo()
    aten = torch.backends.cpu.get_cpu_capability()
    capped = aten.upper() not in ("AVX512", "SVE256", "SVE") and "asimd" not in isa
    onednn = os.environ.get("ONEDNN_MAX_CPU_ISA", "").strip().lower()
    if onednn and onednn not in _ONEDNN_BF16:
        capped = True
    units = bool({"amx_bf16", "avx512_bf16", "bf16"} & set(isa)) and not capped
    forced = os.environ.get("ASCIIVLA_DTYPE", "auto").strip().lower() or "auto"
    if forced not in ("auto", "fp32", "fp16", "bf16", "int8"):
        raise InputError(f"ASCIIVLA_DTYPE={forced!r}: use auto, fp32, fp16, bf16 or int8")
    fbgemm = "fbgemm" in torch.backends.quantized.supported_engines and "avx2" in isa
    int8 = False
    if device.startswith("cuda"):
        dtype, why = ("bf16" if cuda_bf16() else "fp32"), "CUDA"
    else:
        dtype = "bf16" if units else "fp32"
        int8 = False  # measured, not picked: see ASCIIVLA_DTYPE=int8 below and docs/training.md
        why = ("bf16 matrix units" if units else
               "bf16 units present but capped by ATEN_CPU_CAPABILITY/ONEDNN_MAX_CPU_ISA" if {"amx_bf16", "avx512_bf16", "bf16"} & set(isa)
               else "no bf16 units: bf16 would be emulated")
    # fp16 weight copies for the fp32 lean decoder: picked wherever fp32 is and fbgemm runs
    half = device == "cpu" and dtype == "fp32" and fbgemm
    if forced != "auto":
        if forced in ("int8", "fp16") and not (fbgemm and device == "cpu"):
            raise InputError(f"ASCIIVLA_DTYPE={forced} needs the CPU decoder and torch's fbgemm (x86 with AVX2)")
        half = forced == "fp16"
        dtype, int8, why = ("fp32" if forced in ("int8", "fp16") else forced), forced == "int8", f"ASCIIVLA_DTYPE={forced}"
    fp16_rows = FP16_ALL if half else 0
    asked = os.environ.get("ASCIIVLA_ENGINE", "auto").strip().lower() or "auto"
    if asked == "llama.cpp" and forced == "auto" and dtype == "bf16" and device == "cpu":
        dtype, why = "fp32", "llama.cpp (ASCIIVLA_ENGINE) reads an fp32 export"  # the export needs fp32 weights
    engine, gguf = _engine(device, dtype, int8, asked)
    if engine == "hf":
        decoder = "hf modules"
    elif engine == "llama.cpp":
        decoder = f"llama.cpp ({gguf} GGUF of the merged model) + prefix cache + drafted tokens"
    else:
        decoder = ("lean decoder" + (" (int8 layers, smoothed)" if int8 else " (fp16 weights)" if fp16_rows else "")
                   + " + prefix cache + drafted tokens")
    return Capability(device, name, isa, aten, torch.get_num_threads(), units, dtype, decoder, why, int8, engine, gguf,
                      "auto" if asked == "auto" else "ASCIIVLA_ENGINE", fp16_rows)


ENGINES = ("lean", "llama.cpp")
FP16_ALL = 1 << 62  # `Capability.fp16_rows` (= `lean.FP16_ALL`): every product of the lean decoder
GGUF_TYPES = ("F32", "F16", "Q8_0")


def _engine(device: str, dtype: str, int8: bool, forced: str) -> tuple[str, str]:
    """The text decoder for a merged Llama-family model (`forced`: ASCIIVLA_ENGINE, lower-cased), and
    the GGUF type llama.cpp would read."""
    gguf = os.environ.get("ASCIIVLA_GGUF", "F32").strip().upper() or "F32"
    if gguf not in GGUF_TYPES:
        raise InputError(f"ASCIIVLA_GGUF={gguf!r}: use one of {', '.join(GGUF_TYPES)}")
    if forced not in ("auto", *ENGINES):
        raise InputError(f"ASCIIVLA_ENGINE={forced!r}: use auto, {' or '.join(ENGINES)}")
    if device.startswith("cuda"):
        return "hf", gguf
    have = importlib.util.find_spec("llama_cpp") is not None
    if forced == "llama.cpp":
        if not have:
            raise InputError("ASCIIVLA_ENGINE=llama.cpp needs llama-cpp-python: pip install 'asciivla[llamacpp]'")
        if dtype != "fp32" or int8:
            raise InputError("ASCIIVLA_ENGINE=llama.cpp runs fp32 weights (or ASCIIVLA_GGUF=Q8_0): "
                             "leave ASCIIVLA_DTYPE unset or fp32")
        return "llama.cpp", gguf
    return "lean", gguf


def cuda_bf16() -> bool:
    """True where the GPU computes in bf16 natively (Ampere and later, ROCm). Not torch's default
    `is_bf16_supported()`, which also says True on a pre-Ampere GPU that can merely hold bf16 tensors
    (T4, V100: emulated, and the Trainer's bf16 mode is refused there)."""
    import torch

    return bool(torch.cuda.is_bf16_supported(including_emulation=False))


def cuda_missing() -> str | None:
    """Why torch cannot train on a GPU here, in a few words (None where it can)."""
    import torch

    if torch.cuda.is_available():
        return None
    if torch.version.cuda is None and torch.version.hip is None:
        return f"torch {torch.__version__} is a CPU-only build"
    return f"torch {torch.__version__} finds no CUDA device (driver, CUDA_VISIBLE_DEVICES)"


DEVICES = ("auto", "cpu", "cuda")


def train_device(asked: str) -> str:
    """"cpu" or "cuda" for the trainer engine's `--device` (auto: cuda where torch has it). An explicit
    cuda is never turned into the CPU: without CUDA it is refused (one line, exit 2), since a run meant
    for a GPU would otherwise spend hours on the CPU before anyone noticed."""
    if asked not in DEVICES:
        raise InputError(f"--device {asked!r}: use {', '.join(DEVICES)}")
    if asked == "cpu":
        return "cpu"
    missing = cuda_missing()
    if asked == "cuda" and missing:
        raise InputError(f"--device cuda: {missing}; install a CUDA build of torch, or use --device cpu")
    return "cpu" if missing else "cuda"


@dataclass(frozen=True)
class Precision:
    """How the trainer engine holds and computes a run (`train_precision`)."""

    load: str  # "bf16", "fp16" or "fp32": the dtype the base model's weights are loaded in
    amp: str  # "bf16", "fp16" or "none": the Trainer's mixed precision (TrainingArguments bf16 / fp16)
    why: str

    @property
    def torch_dtype(self):
        import torch

        return {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}[self.load]


def train_precision(name: str = "auto", device: str | None = None) -> Precision:
    """The training half of the dtype rule, for `--dtype` (auto, bf16, fp32) on `device`.

    - CUDA with native bf16 (Ampere and later): bf16 weights, bf16 autocast.
    - CUDA without it (pre-Ampere: T4, V100), auto: fp16 weights with fp16 autocast and the Trainer's
      loss scaling (fp16=True); the LoRA weights stay fp32 (peft upcasts an adapter on a half base), so
      the scaler unscales fp32 gradients. An explicit bf16 is refused there.
    - the CPU: bf16 weights with bf16 units, else fp32 (`capability()`); no autocast.
    - fp32 anywhere: fp32 weights and no autocast.
    The inference settings ASCIIVLA_ENGINE and ASCIIVLA_DTYPE choose a decoder, not how a run trains."""
    import torch

    if name not in ("auto", "bf16", "fp32"):
        raise InputError(f"dtype {name!r}: use auto, bf16 or fp32")
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if not device.startswith("cuda"):
        units = capability(device).bf16_units
        load = name if name != "auto" else "bf16" if units else "fp32"
        why = f"--dtype {name}" if name != "auto" else "CPU with bf16 units" if units else "CPU without bf16 units"
        return Precision(load, "none", why)
    if name == "fp32":
        return Precision("fp32", "none", "--dtype fp32")
    if cuda_bf16():
        return Precision("bf16", "bf16", "GPU with bf16")
    if name == "bf16":
        raise InputError("--dtype bf16: this GPU has no native bf16 (pre-Ampere); use --dtype auto "
                         "(fp16 with loss scaling) or --dtype fp32")
    return Precision("fp16", "fp16", "GPU without bf16: fp16 with loss scaling")


def torch_dtype(name: str = "auto", device: str | None = None, training: bool = False):
    """The torch dtype for "auto" (the capability's pick), "bf16" or "fp32". With `training`, "auto" is
    the hardware's rule alone (`train_precision`: bf16 with bf16 units or a bf16 GPU, else fp32; the
    fp16 of a pre-Ampere GPU needs the Trainer's loss scaling, so a loop without it stays fp32)."""
    import torch

    if name == "auto" and training:
        name = "bf16" if train_precision("auto", device).load == "bf16" else "fp32"
    elif name == "auto":
        name = capability(device).dtype
    if name not in ("bf16", "fp32"):
        raise InputError(f"dtype {name!r}: use auto, bf16 or fp32")
    return torch.bfloat16 if name == "bf16" else torch.float32


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed memory for reuse instead of handing it back to the kernel.

    By default every buffer over 32 MB (attention scores, logits, activations of a batch) is a fresh
    mmap that is unmapped when freed, so the next step takes one page fault per 4 KB touched and
    spends most of its time in the kernel (seen as ~90 % system time while training on a 2-core CPU).
    With mmap off and no trimming, the heap keeps those pages. No-op where glibc is not the allocator.
    Returns whether the settings took."""
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_top_pad, m_mmap_max = -1, -2, -4
    return bool(mallopt(m_mmap_max, 0) and mallopt(m_trim_threshold, 2**30) and mallopt(m_top_pad, 64 * 2**20))


def cpu_clock(stat: str | Path = "/proc/stat") -> tuple[int, int] | None:
    """(stolen, total) CPU time in clock ticks since boot, summed over CPUs, from the "cpu" line of
    /proc/stat; None where there is no such file. On a virtual machine "steal" is the time the
    hypervisor gave this guest's CPUs to other guests: while it is high, timings are slower and
    noisier than the machine can run (seen here: 27 % of a 2-core KVM guest's time during a bench)."""
    try:
        first = Path(stat).read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if not first or first[0] != "cpu" or len(first) < 9:
        return None
    ticks = [int(v) for v in first[1:]]
    return ticks[7], sum(ticks[:8])  # user nice system idle iowait irq softirq steal (guest is within user)


def steal_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU time stolen by the hypervisor between two `cpu_clock()` readings (None if unknown)."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])
