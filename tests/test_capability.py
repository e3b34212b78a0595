"""The capability probe: one rule picks the dtype from the CPU's bf16 units, caps and overrides."""

from __future__ import annotations

import os
import sys

import pytest

torch = pytest.importorskip("torch")

from asciivla.core.errors import InputError  # noqa: E402
from asciivla.inference import hardware  # noqa: E402

AMX = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16")
ZEN = ("avx2", "fma")
SKYLAKE = ("avx2", "fma", "avx512f")


@pytest.fixture
def cpu(monkeypatch):
    """Set the CPU the probe reads: cpu(flags, aten) (and clear the dtype/oneDNN variables)."""
    for var in ("ASCIIVLA_DTYPE", "ONEDNN_MAX_CPU_ISA", "ASCIIVLA_ENGINE", "ASCIIVLA_GGUF"):
        monkeypatch.delenv(var, raising=False)

    def set_cpu(flags, aten="AVX512"):
        monkeypatch.setattr(hardware, "_cpuinfo", lambda: ("a test CPU", tuple(flags)))
        monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: aten)
    return set_cpu


FBGEMM = "fbgemm" in torch.backends.quantized.supported_engines


@pytest.mark.parametrize("flags, aten, dtype", [
    (AMX, "AVX512", "bf16"),      # AMX-BF16 Xeon
    (AMX, "AVX2", "fp32"),        # the same machine with torch's kernels capped at AVX2 (the AVX2 path emulated)
    (SKYLAKE, "AVX512", "fp32"),  # AVX-512 without BF16: bf16 would be emulated
    (ZEN, "AVX2", "fp32"),        # AMD Zen 1-3, AVX2 laptops
    ((), "DEFAULT", "fp32"),      # nothing read
])
def test_dtype_follows_the_bf16_units(cpu, flags, aten, dtype):
    cpu(flags, aten)
    cap = hardware.capability("cpu")
    assert cap.dtype == dtype and cap.bf16_units == (dtype == "bf16")
    assert not cap.int8 and "int8" not in cap.decoder  # int8 only when asked for (ASCIIVLA_DTYPE=int8)
    # fp16 weight copies for the fp32 lean decoder wherever fbgemm runs (x86 with AVX2), never on the bf16 path
    half = dtype == "fp32" and FBGEMM and "avx2" in flags
    assert (cap.fp16_rows > 0) == half and ("fp16 weights" in cap.decoder) == half
    assert hardware.cpu_has_bf16() == (dtype == "bf16")
    assert hardware.torch_dtype("auto", "cpu") == (torch.bfloat16 if dtype == "bf16" else torch.float32)
    assert "a test CPU" in cap.line() and cap.dtype in cap.line() and aten in cap.line()
    assert cap.as_dict()["isa"] == list(flags)


def test_onednn_cap_and_the_override(cpu, monkeypatch):
    cpu(AMX)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert hardware.capability("cpu").dtype == "fp32"
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE_AMX")
    assert hardware.capability("cpu").dtype == "bf16"
    monkeypatch.setenv("ASCIIVLA_DTYPE", "fp32")  # time the exact fp32 path on an AMX machine
    cap = hardware.capability("cpu")
    assert cap.dtype == "fp32" and cap.bf16_units and "ASCIIVLA_DTYPE" in cap.why and cap.fp16_rows == 0
    if FBGEMM:
        monkeypatch.setenv("ASCIIVLA_DTYPE", "fp16")  # the no-bf16 CPUs' path on an AMX machine
        cap = hardware.capability("cpu")
        assert cap.dtype == "fp32" and cap.fp16_rows > 0 and not cap.int8 and "fp16 weights" in cap.line()
        assert hardware.torch_dtype("auto") == torch.float32  # the model (and training) stays fp32
        cpu(ZEN, "AVX2")
        monkeypatch.setenv("ASCIIVLA_DTYPE", "fp32")
        assert hardware.capability("cpu").fp16_rows == 0  # exact fp32 where fp16 copies are the pick
        cpu(AMX)
    cpu(ZEN, "AVX2")
    monkeypatch.setenv("ASCIIVLA_DTYPE", "bf16")
    assert hardware.capability("cpu").dtype == "bf16"
    assert hardware.torch_dtype("auto") == torch.bfloat16  # what both training engines and HFPolicy load
    if FBGEMM:
        monkeypatch.setenv("ASCIIVLA_DTYPE", "int8")
        cap = hardware.capability("cpu")
        assert cap.dtype == "fp32" and cap.int8 and "int8" in cap.line()
        assert hardware.torch_dtype("auto") == torch.float32  # training stays float
    cpu((), "DEFAULT")
    for forced in ("int8", "fp16"):
        monkeypatch.setenv("ASCIIVLA_DTYPE", forced)
        with pytest.raises(InputError, match="fbgemm"):
            hardware.capability("cpu")
    cpu(ZEN, "AVX2")
    monkeypatch.setenv("ASCIIVLA_DTYPE", "fp8")
    with pytest.raises(InputError, match="ASCIIVLA_DTYPE"):
        hardware.capability("cpu")
    monkeypatch.delenv("ASCIIVLA_DTYPE")
    with pytest.raises(InputError):
        hardware.torch_dtype("int4")
    assert hardware.torch_dtype("fp32") == torch.float32


@pytest.mark.parametrize("installed", [True, False])
def test_engine_is_lean_everywhere_and_llama_cpp_only_when_asked_for(cpu, monkeypatch, installed):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: (object() if installed else None) if name == "llama_cpp" else real(name, *a))
    for flags, aten in [(ZEN, "AVX2"), (SKYLAKE, "AVX512"), (AMX, "AVX512"), ((), "DEFAULT")]:
        cpu(flags, aten)  # installed or not: the lean decoder (fp16 copies where fp32) was the faster engine
        cap = hardware.capability("cpu")
        assert cap.engine == "lean" and "llama.cpp" not in cap.decoder and cap.gguf == "F32", (flags, cap)
    cpu(ZEN, "AVX2")
    monkeypatch.setenv("ASCIIVLA_ENGINE", "lean")
    assert hardware.capability("cpu").engine == "lean"
    monkeypatch.setenv("ASCIIVLA_ENGINE", "llama.cpp")
    if installed:
        cap = hardware.capability("cpu")
        assert cap.engine == "llama.cpp" and "llama.cpp (F32 GGUF" in cap.decoder and cap.why_engine == "ASCIIVLA_ENGINE"
        cpu(SKYLAKE)
        assert hardware.capability("cpu").engine == "llama.cpp"
        cpu(AMX)  # a bf16 pick gives way to the fp32 weights llama.cpp's export needs; an asked-for bf16 does not
        cap = hardware.capability("cpu")
        assert cap.engine == "llama.cpp" and cap.dtype == "fp32" and "llama.cpp" in cap.why
        cpu(SKYLAKE)
        monkeypatch.setenv("ASCIIVLA_GGUF", "q8_0")
        assert hardware.capability("cpu").gguf == "Q8_0" and "Q8_0 GGUF" in hardware.capability("cpu").decoder
        monkeypatch.setenv("ASCIIVLA_DTYPE", "bf16")
        with pytest.raises(InputError, match="fp32"):
            hardware.capability("cpu")
        monkeypatch.delenv("ASCIIVLA_DTYPE")
    else:
        with pytest.raises(InputError, match="llamacpp"):
            hardware.capability("cpu")
    monkeypatch.setenv("ASCIIVLA_ENGINE", "onnx")
    with pytest.raises(InputError, match="ASCIIVLA_ENGINE"):
        hardware.capability("cpu")
    monkeypatch.setenv("ASCIIVLA_ENGINE", "auto")
    monkeypatch.setenv("ASCIIVLA_GGUF", "Q4_K")
    with pytest.raises(InputError, match="ASCIIVLA_GGUF"):
        hardware.capability("cpu")


def test_this_machine_is_read():
    cap = hardware.capability("cpu")
    assert cap.aten == torch.backends.cpu.get_cpu_capability() and cap.threads == torch.get_num_threads()
    if os.environ.get("ATEN_CPU_CAPABILITY", "").lower() == "avx2":  # CI's second pass: the AVX2 path
        assert cap.aten == "AVX2" and cap.dtype == "fp32" and not cap.bf16_units
        assert (cap.fp16_rows > 0) == (FBGEMM and os.environ.get("ASCIIVLA_DTYPE", "auto") in ("auto", "fp16"))
    if sys.platform.startswith("linux") and os.uname().machine == "x86_64" and os.path.exists("/proc/cpuinfo"):
        assert "avx2" in cap.isa and cap.cpu != "unknown CPU"  # every x86-64 CPU this project meets has AVX2


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_keep_freed_memory_takes_on_glibc():
    import ctypes.util

    if ctypes.util.find_library("c") is None:
        pytest.skip("no libc found by ctypes")
    assert hardware.keep_freed_memory() is True
    a = torch.empty(64 * 2**20 // 4)  # 64 MB, over glibc's largest mmap threshold: now from the heap
    a.fill_(1.0)
    assert float(a.sum()) == a.numel()


def test_steal_share_reads_the_hypervisors_share_off_proc_stat(tmp_path):
    stat = tmp_path / "stat"
    #                 user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  600 10 40 300 5 0 5 40 0 0\ncpu0 300 5 20 150 2 0 2 20 0 0\n")
    a = hardware.cpu_clock(stat)
    assert a == (40, 1000)
    stat.write_text("cpu  750 10 50 330 5 0 5 90 0 0\n")
    b = hardware.cpu_clock(stat)
    assert b == (90, 1240)
    assert hardware.steal_share(a, b) == pytest.approx(50 / 240)
    assert hardware.steal_share(b, a) is None  # time does not run backwards
    assert hardware.cpu_clock(tmp_path / "missing") is None
    stat.write_text("intr 1 2 3\n")
    assert hardware.cpu_clock(stat) is None
    assert hardware.steal_share(None, b) is None
