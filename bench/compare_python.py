#!/usr/bin/python3
"""bench/compare's Python side (issue 29): times nemo_cpp's encode and decode cases in a
process of its own, without torch (whose OpenMP threads, spinning after its own calls, would
share the CPU and the process's CPU time with the module's in bench/compare's process).

  bench/compare_python.py BUILD WEIGHTS THREADS INPUTS.npz CASE...

CASE is a nemo.cpp benchmark name, BM_ModelDecode/Q or BM_ModelEncode/T; each is run once
to warm up, then once timed. Prints {case: {"wall": s, "cpu": s}} as JSON.
"""
import json
import os
import sys
import time

import numpy as np


def main(build, weights, threads, inputs, *cases):
    sys.path.insert(0, os.path.join(build, "python"))
    import nemo_cpp

    model = nemo_cpp.Model.from_checkpoint(weights, threads=int(threads))
    x = np.load(inputs)
    calls = {}
    for b in cases:
        name, _, arg = b.partition("/")
        if name == "BM_ModelDecode":
            calls[b] = lambda q=int(arg): model.decode_images(x["queries"][:, :q], x["nemo"])
        elif name == "BM_ModelEncode":
            calls[b] = lambda t=int(arg): model.encode_images(x["templates"][:, :t], x["points"])
        else:
            sys.exit(f"{b}: not an encode or decode case")
    out = {}
    for b, call in calls.items():
        call()
        s, c = time.perf_counter(), time.process_time()
        call()
        out[b] = {"wall": time.perf_counter() - s, "cpu": time.process_time() - c}
    print(json.dumps(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
