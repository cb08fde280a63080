"""Run every benchmark and write one markdown file (``make bench``)."""

from __future__ import annotations

import argparse
import datetime
import platform
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(HERE / "results.md"))
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    parts = [f"# svo-infer benchmarks\n\n{datetime.date.today()} · {platform.processor() or platform.machine()} · "
             f"Python {platform.python_version()}\n"]
    scripts = ["bench_posterior.py", "bench_diffusion.py"] + [
        s.name for s in sorted(HERE.glob("bench_*.py")) if s.name not in ("bench_posterior.py", "bench_diffusion.py")]
    for script in scripts:
        cmd = [sys.executable, str(HERE / script)] + (["--quick"] if args.quick or script == "bench_diffusion.py" else [])
        print("running", " ".join(cmd), flush=True)
        res = subprocess.run(cmd, capture_output=True, text=True)
        body = res.stdout if res.returncode == 0 else f"FAILED ({res.returncode})\n```\n{res.stderr[-2000:]}\n```"
        parts.append(f"## {script}\n\n{body}\n")
        print(body)
    Path(args.out).write_text("\n".join(parts))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
