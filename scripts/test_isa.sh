#!/usr/bin/env bash
# The float_sensitive tests under each CPU vector ISA that torch can dispatch to on this machine, with numpy's
# AVX-512 kernels off: a result that moves with the ISA fails here, not on the next machine.
# Usage: scripts/test_isa.sh PYTHON [ISA ...]   (ISA: default, avx2, avx512; none given = all this CPU has)
set -euo pipefail
py=$1
shift
isas=("$@")
if [ ${#isas[@]} -eq 0 ]; then
  cap=$("$py" -c 'import torch; print(torch.backends.cpu.get_cpu_capability())')
  isas=(default)
  case $cap in AVX2) isas+=(avx2) ;; AVX512*) isas+=(avx2 avx512) ;; esac
fi
# numpy refuses names it does not dispatch to: ask it which of its dispatch targets are AVX-512 levels.
npy_off=$("$py" -c '
import numpy as np
mod = np._core if hasattr(np, "_core") else np.core
print(" ".join(t for t in mod._multiarray_umath.__cpu_dispatch__ if t.startswith("AVX512") or t == "X86_V4"))')
failed=""
for isa in "${isas[@]}"; do
  echo "== ATEN_CPU_CAPABILITY=$isa NPY_DISABLE_CPU_FEATURES=\"$npy_off\""
  ATEN_CPU_CAPABILITY=$isa NPY_DISABLE_CPU_FEATURES=$npy_off "$py" -m pytest -q -m float_sensitive \
    -p no:cacheprovider || failed="$failed $isa"
done
if [ -n "$failed" ]; then echo "test-isa: float_sensitive tests failed under:$failed"; exit 1; fi
