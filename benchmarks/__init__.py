"""CPU/CUDA benchmarks, run by hand (`make bench` or `python -m benchmarks.bench_NAME`), never as tests."""
