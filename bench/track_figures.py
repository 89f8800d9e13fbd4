#!/usr/bin/python3
"""The figures of issue 31 from a `nemo track` JSON-lines file (one run).

  bench/track_figures.py RUN.jsonl [--absent-from FRAME]

Prints the processed frames per second (lines over the span of their time stamps, which
with --realtime is the wall clock of the run), the frames dropped, the median and p95 of
latency_ms (capture to line), the median of each stage, and, with --absent-from, the
median work per frame (the stages after the wait) of the source frames before FRAME (the
object in view) and from FRAME on (not).
"""
import argparse
import json
import statistics


def p95(values):
    s = sorted(values)
    return s[min(len(s) - 1, int(0.95 * len(s)))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("--absent-from", type=int)
    args = ap.parse_args()
    lines = [json.loads(l) for l in open(args.jsonl)]
    span = lines[-1]["t"] - lines[0]["t"]
    print(f"{len(lines)} frames processed, {sum(l['dropped_before'] for l in lines)} dropped; "
          f"{(len(lines) - 1) / span if span > 0 else float('nan'):.2f} processed frames/s")
    lat = [l["latency_ms"] for l in lines]
    print(f"latency_ms median {statistics.median(lat):.0f}, p95 {p95(lat):.0f}")
    print("stage medians (ms): " + ", ".join(
        f"{k} {statistics.median(l['stages_ms'][k] for l in lines):.1f}" for k in lines[0]["stages_ms"]))
    if args.absent_from is not None:
        work = {True: [], False: []}
        for l in lines:
            work[l["frame"] < args.absent_from].append(
                sum(v for k, v in l["stages_ms"].items() if k != "wait"))
        for present in (True, False):
            if work[present]:
                print(f"object {'in view' if present else 'absent'}: median work "
                      f"{statistics.median(work[present]):.0f} ms per frame ({len(work[present])} frames)")


if __name__ == "__main__":
    main()
