"""Run every ``benchmarks/bench_*.py`` module that defines ``run() -> dict``.

Prints one JSON document on stdout: ``{"cpu_count": ..., "benchmarks": {name: result}}``;
progress goes to stderr. A benchmark that fails reports ``{"error": "..."}`` instead of
stopping the others. ``python -m benchmarks kernel floors`` runs only the named ones.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time
import traceback
from pathlib import Path


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):
        try:
            return obj.item()
        except (TypeError, ValueError):
            pass
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def main(argv: list[str]) -> int:
    here = Path(__file__).resolve().parent
    names = sorted(p.stem[len("bench_"):] for p in here.glob("bench_*.py"))
    if argv:
        unknown = sorted(set(argv) - set(names))
        if unknown:
            print(f"unknown benchmark(s) {unknown}; available: {names}", file=sys.stderr)
            return 2
        names = [n for n in names if n in argv]
    results = {}
    for name in names:
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(f"benchmarks.bench_{name}")
            if not callable(getattr(mod, "run", None)):
                continue
            results[name] = mod.run()
        except Exception as exc:  # report and go on with the other benchmarks
            traceback.print_exc(file=sys.stderr)
            results[name] = {"error": f"{type(exc).__name__}: {exc}"}
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr,
              flush=True)
    doc = {"cpu_count": os.cpu_count(), "benchmarks": results}
    sys.stdout.write(json.dumps(_jsonable(doc), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
