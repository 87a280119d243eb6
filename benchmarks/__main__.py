"""Run every `benchmarks/bench_*.py` module's `main()` in turn (`make bench`)."""

import importlib
import pkgutil
import sys
from pathlib import Path


def main() -> None:
    found = pkgutil.iter_modules([str(Path(__file__).parent)])
    names = sorted(m.name for m in found if m.name.startswith("bench_"))
    only = set(sys.argv[1:])
    for name in names:
        if only and name not in only and name.removeprefix("bench_") not in only:
            continue
        print(f"\n=== {name} ===", flush=True)
        sys.argv = [name]  # each benchmark parses its own flags; run them with their defaults here
        importlib.import_module(f"benchmarks.{name}").main()


if __name__ == "__main__":
    main()
