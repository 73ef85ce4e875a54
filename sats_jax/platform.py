"""Which formulation of the network and the decoder each backend runs: chosen here, once.

The library computes the same numbers two ways where the two kinds of hardware
want different programs (a CPU's XLA runs some gathers and convolutions far
below its matmul rate; a GPU pays per kernel launch).  Which way is an
``impl`` field of the config that is compiled in, as MJX's ``put_model(...,
impl=...)`` does: ``DecodeConfig.impl`` for the decoder, ``ModelConfig.impl``
for the network.  ``None`` there means "the default backend's", resolved by
``resolve`` when an entry point (``decode``, ``decode_batch``, a streaming
call, a network apply) is traced; a caller that places work on another device
than the default one sets the impl it wants (``impl="cpu"`` decodes on a GPU
host's CPU).  Nothing else in ``sats_jax`` asks JAX which backend it runs on.

``FASTEST[impl]`` holds what was measured fastest on each: the defaults every
entry point takes when its config leaves the field unset.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import sys

import jax

IMPLS = ("cpu", "gpu")


@dataclasses.dataclass(frozen=True)
class Formulation:
  """What one impl runs by default (``benchmarks/`` measured each against its alternatives).

  Attributes:
    decode_unroll: the decoder's step scan's unroll (``DecodeConfig.unroll``): 2 on a GPU, where the
      batched decoder is faster with it and its outputs the same (``decoder_speed.py``'s ``unroll_1`` row
      beside the default); 1 on a CPU, where a loop trip costs nothing.
    plane_gather: how a kept branch reads its parent's planes (``DecodeConfig.plane_gather``): XLA's
      gathers on a CPU, the fused Pallas step (``decode.fused``) on a GPU.
    gather_matmul: the decoder's gathers along the beam axis as a one-hot matmul (``beam.gather_beams``):
      XLA's CPU gather along the minor axis moves one element at a time.
    conv_im2col: the network's stride-1 convs as one im2col matmul (``network.stride1_conv``): XLA's CPU
      convolution runs the decoder's last layer far below the matmul rate; a GPU keeps cuDNN's conv.
    phase_softmax: inference's transitions softmaxed on the last layer's phase outputs, before the
      depth-to-space (``network.SubpixelConvTranspose``): XLA's CPU reduces the minor axis of 10 slowly; a GPU
      takes the softmax of the logits.
    stream_unroll: the LSTM's and the decoder's scans' unroll in ``StreamInference`` (the assistant's call):
      4 and 5 the fastest of 1, 2, 4, 5, 10 and all on an H100; 1 on a 2-core CPU.
    stream_split: ``StreamInference`` runs its call as two programs, the network's then the decoder's (faster
      on a 2-core CPU; one program on a GPU).
  """
  decode_unroll: int
  plane_gather: str
  gather_matmul: bool
  conv_im2col: bool
  phase_softmax: bool
  stream_unroll: int
  stream_split: bool


FASTEST = {
    "cpu": Formulation(decode_unroll=1, plane_gather="take", gather_matmul=True, conv_im2col=True,
                       phase_softmax=True, stream_unroll=1, stream_split=True),
    "gpu": Formulation(decode_unroll=2, plane_gather="pallas", gather_matmul=False, conv_im2col=False,
                       phase_softmax=False, stream_unroll=5, stream_split=False),
}


def default_impl() -> str:
  """The impl of JAX's default backend: ``"cpu"`` on a CPU, ``"gpu"`` on anything else."""
  return "cpu" if jax.default_backend() == "cpu" else "gpu"


def check_impl(impl, where: str = "impl") -> str | None:
  """``impl`` if it is None or one of ``IMPLS``; else a ValueError naming ``where``."""
  if impl is not None and impl not in IMPLS:
    raise ValueError(f"{where} must be None (the default backend's) or one of {', '.join(IMPLS)}, got {impl!r}")
  return impl


def resolve(impl: str | None) -> str:
  """``impl``, or the default backend's when it is None."""
  return default_impl() if check_impl(impl) is None else impl


def fastest(impl: str | None = None) -> Formulation:
  """``FASTEST`` of ``impl`` (None: the default backend's)."""
  return FASTEST[resolve(impl)]


# glibc's mallopt parameters (malloc.h) and the values ``keep_host_memory`` sets.
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
KEPT_TRIM_BYTES = 1 << 30      # free memory at the heap's top handed back to the OS only beyond 1 GiB
KEPT_TOP_PAD_BYTES = 1 << 28   # the heap grows by 256 MiB more than asked
KEPT_MMAP_BYTES = 32 << 20     # blocks up to 32 MiB (glibc's largest setting) from the heap, not mmap


def keep_host_memory() -> bool:
  """Keeps freed host memory in the process (glibc's allocator), so XLA's CPU buffers are not faulted in anew.

  A 64x64 prediction on the CPU allocates and frees tens of MB per call (the transitions alone are 31 MiB).
  glibc serves such blocks by mmap and hands freed memory at the heap's top back to the OS, so every call
  page-faults its buffers in again; with the network and the decoder called in turn, that was a third of
  the prediction's time on a 2-core host (``benchmarks/cpu_latency.py --allocator``).  This sets glibc's trim
  threshold, top pad and mmap threshold so that the memory stays: the process keeps up to 1 GiB it no longer
  uses.  Process-wide, so the entry points call it (``sats``, ``benchmarks/cpu_latency.py``), not the
  library.  Returns whether it was applied (False off glibc, e.g. on macOS).
  """
  if not sys.platform.startswith("linux"):
    return False
  try:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    mallopt = libc.mallopt
  except (OSError, AttributeError):
    return False
  mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
  return all(mallopt(param, value) == 1 for param, value in (
      (_M_TRIM_THRESHOLD, KEPT_TRIM_BYTES), (_M_TOP_PAD, KEPT_TOP_PAD_BYTES), (_M_MMAP_THRESHOLD, KEPT_MMAP_BYTES)))
