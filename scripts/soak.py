"""Soak and fault checks of ``twinspect inspect --dataset`` (issue 14): resident memory per frame over a long run,
SIGKILL at random moments and resume, identity of the outputs, peak RSS of a command.

    python scripts/soak.py rss -- twinspect synth ...            peak RSS of one command (JSON on stderr)
    python scripts/soak.py reference --dataset D --out O --log L  one uninterrupted run, RSS after every frame
    python scripts/soak.py killresume --dataset D --out O --kills 5 --seed 1
    python scripts/soak.py compare A B                           outputs identical? (timings ignored, see below)
    python scripts/soak.py plot L PNG                            RSS per frame, growth from frame 100 to the end

``compare`` ignores exactly: in ``scenes/*/results/*.json`` the keys ``timings_ms`` and ``peak_rss_mb`` (wall times
and the process's peak memory); in ``manifest.json`` the SHA-256 of those result files (checked instead against
the files of each tree). Every other file must be byte-identical.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

CLI = [sys.executable, "-c", "import sys; from twinspect.cli import main; sys.exit(main())"]
TIMING_KEYS = ("timings_ms", "peak_rss_mb")


def cmd_rss(argv: list[str]) -> dict:
    """Run ``argv``; wall time, exit code, peak RSS of its largest process (getrusage) and of its process tree
    (sum, polled every 0.1 s)."""
    t0 = time.time()
    proc = subprocess.Popen(argv)
    ps = psutil.Process(proc.pid)
    tree_peak = 0
    while proc.poll() is None:
        try:
            tree_peak = max(tree_peak, sum(p.memory_info().rss for p in [ps, *ps.children(recursive=True)]))
        except psutil.Error:
            pass
        time.sleep(0.1)
    return {"cmd": " ".join(argv), "rc": proc.returncode, "wall_s": round(time.time() - t0, 1),
            "peak_rss_mb_largest_process": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1),
            "peak_rss_mb_process_tree": round(tree_peak / 2**20, 1)}


def cmd_reference(dataset: str, out: str, log: str) -> dict:
    """``twinspect inspect --dataset`` in this process, with the resident memory logged after every frame."""
    from twinspect.cli import main
    from twinspect.inspect.pipeline import Inspector

    me = psutil.Process()
    inspect = Inspector.inspect
    t0 = time.time()
    with open(log, "w") as fh:
        n = 0

        def logged(self, *args, **kwargs):
            nonlocal n
            res = inspect(self, *args, **kwargs)
            n += 1
            fh.write(json.dumps({"frame": n, "rss_mb": me.memory_info().rss / 2**20, "t_s": time.time() - t0}) + "\n")
            fh.flush()
            return res

        Inspector.inspect = logged  # type: ignore[method-assign]
        rc = main(["inspect", "--dataset", dataset, "--out", out, "-q"])
    return {"rc": rc, "frames": n, "wall_s": round(time.time() - t0, 1),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


def _units(out: Path) -> int:
    try:
        return len(json.loads((out / "manifest.json").read_text())["units"])
    except (OSError, ValueError, KeyError):
        return 0


def cmd_killresume(dataset: str, out: str, kills: int, seed: int, max_delay: float) -> dict:
    """Run ``inspect --dataset`` and SIGKILL it at ``kills`` random moments, resuming after each, then let a last
    run finish. A moment is a random point of progress (the manifest holding a random number of finished scenes,
    seeded) plus a random delay of up to ``max_delay`` s, so it falls anywhere in a scene: reading, inspecting,
    writing. Report what each kill left and that no temp file stays."""
    rng = np.random.default_rng(seed)
    n_scenes = sum(1 for p in (Path(dataset) / "scenes").glob("[0-9]*") if p.is_dir())
    targets = np.sort(rng.choice(np.arange(1, n_scenes), kills, replace=False))
    out_p = Path(out)
    rows = []
    for k, target in enumerate(targets):
        before = _units(out_p)
        proc = subprocess.Popen([*CLI, "inspect", "--dataset", dataset, "--out", out, "-q"])
        t0 = time.time()
        while proc.poll() is None and _units(out_p) < target:
            time.sleep(0.2)
        delay = float(rng.uniform(0.0, max_delay))
        time.sleep(delay)
        if proc.poll() is not None:
            rows.append({"kill": k + 1, "note": "run ended before the kill", "rc": proc.returncode})
            break
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        tmp = sorted(str(p.relative_to(out_p)) for p in out_p.rglob(".*.tmp"))
        rows.append({"kill": k + 1, "at_scene": int(target), "delay_s": round(delay, 2),
                     "after_s": round(time.time() - t0, 1), "rc": proc.returncode, "scenes_before": before,
                     "scenes_after": _units(out_p), "temp_files_left_by_kill": tmp})
    t0 = time.time()
    final = subprocess.run([*CLI, "inspect", "--dataset", dataset, "--out", out, "--json", "-q"],
                           capture_output=True, text=True)
    info = json.loads(final.stdout) if final.returncode == 0 else {"stderr": final.stderr}
    return {"kills": rows, "final_rc": final.returncode, "final_run": info, "final_wall_s": round(time.time() - t0, 1),
            "temp_files_at_end": sorted(str(p) for p in out_p.rglob(".*.tmp")), "scenes": _units(out_p)}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _normal(path: Path, root: Path) -> bytes | dict:
    """What ``compare`` compares of a file: the bytes, or the JSON without the ignored keys."""
    rel = path.relative_to(root)
    if rel.parts[0] == "scenes" and rel.parent.name == "results" and path.suffix == ".json":
        d = json.loads(path.read_text())
        return {k: v for k, v in d.items() if k not in TIMING_KEYS}
    if rel == Path("manifest.json"):
        d = json.loads(path.read_text())
        for unit in d["units"].values():
            for f, sha in unit["files"].items():
                if "/results/" in f and _sha(root / f) != sha:
                    raise SystemExit(f"{root}: manifest checksum of {f} does not match the file")
            unit["files"] = {f: (sha if "/results/" not in f else "checked") for f, sha in unit["files"].items()}
        return d
    return path.read_bytes()


def cmd_compare(a: str, b: str) -> dict:
    ra, rb = Path(a), Path(b)
    fa = {p.relative_to(ra) for p in ra.rglob("*") if p.is_file()}
    fb = {p.relative_to(rb) for p in rb.rglob("*") if p.is_file()}
    differ = sorted(str(f) for f in fa & fb if _normal(ra / f, ra) != _normal(rb / f, rb))
    return {"files_a": len(fa), "files_b": len(fb), "only_in_a": sorted(map(str, fa - fb))[:20],
            "only_in_b": sorted(map(str, fb - fa))[:20], "differ": differ[:20], "n_differ": len(differ),
            "identical": fa == fb and not differ, "ignored": "results/*.json: timings_ms, peak_rss_mb; manifest.json: "
            "the SHA-256 of those result files (verified against each tree's own files)"}


def cmd_plot(log: str, png: str) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in open(log)]
    frame = np.array([r["frame"] for r in rows])
    rss = np.array([r["rss_mb"] for r in rows])
    i100 = int(np.searchsorted(frame, 100))
    tail = rss[i100:]
    slope = float(np.polyfit(frame[i100:], tail, 1)[0]) * 1000 if len(tail) > 1 else 0.0
    summary = {"frames": int(frame[-1]), "rss_mb_at_frame_1": round(float(rss[0]), 1),
               "rss_mb_at_frame_100": round(float(rss[i100]), 1), "rss_mb_at_last_frame": round(float(rss[-1]), 1),
               "growth_mb_100_to_last": round(float(rss[-1] - rss[i100]), 1),
               "max_above_frame_100_mb": round(float(tail.max() - rss[i100]), 1),
               "fit_slope_mb_per_1000_frames": round(slope, 2), "peak_rss_mb": round(float(rss.max()), 1)}
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(frame, rss, lw=0.8)
    ax.axvline(100, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("frame")
    ax.set_ylabel("resident memory [MB]")
    ax.set_title(f"inspect --dataset, {summary['frames']} frames: {summary['growth_mb_100_to_last']:+.1f} MB from "
                 f"frame 100 to the last (max {summary['max_above_frame_100_mb']:+.1f})", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("rss")
    p.add_argument("argv", nargs=argparse.REMAINDER)
    p = sub.add_parser("reference")
    for a in ("--dataset", "--out", "--log"):
        p.add_argument(a, required=True)
    p = sub.add_parser("killresume")
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--kills", type=int, default=5)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--max-delay-s", type=float, default=9.0, help="kill this long (at most) after the target scene")
    p = sub.add_parser("compare")
    p.add_argument("a")
    p.add_argument("b")
    p = sub.add_parser("plot")
    p.add_argument("log")
    p.add_argument("png")
    args = ap.parse_args()
    if args.cmd == "rss":
        result = cmd_rss([a for a in args.argv if a != "--"])
    elif args.cmd == "reference":
        result = cmd_reference(args.dataset, args.out, args.log)
    elif args.cmd == "killresume":
        result = cmd_killresume(args.dataset, args.out, args.kills, args.seed, args.max_delay_s)
    elif args.cmd == "compare":
        result = cmd_compare(args.a, args.b)
    else:
        result = cmd_plot(args.log, args.png)
    print(json.dumps(result, indent=1))
    if os.environ.get("SOAK_STRICT") and args.cmd == "compare" and not result["identical"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
