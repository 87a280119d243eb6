"""CPU/CUDA benchmarks: run by hand (`make bench` or `python -m benchmarks.bench_<name>`), never as timed tests."""
