"""Profile one fitting step (value and gradient of the fitting loss) of a model on the bench
scene and print the XLA kernels that take the most time.

    .venv/bin/python benchmarks/profile_step.py wrap [--res 256] [--lights 7]

Uses jax.profiler's Perfetto trace (three steps after a warm-up); times are per step, ms.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import tempfile

import jax

from difftrans.bench import timing
from difftrans.passes import PassOptions
from difftrans.render.model import prior_from_scene
from difftrans.render.registry import make_model


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--lights", type=int, default=7)
    ap.add_argument("--top", type=int, default=12)
    a = ap.parse_args()
    passes = PassOptions(shadow_resolution=512, uv_resolution=128, backdrop_spp=4)
    prior = prior_from_scene(timing.bench_scene(a.res, a.lights))
    model = make_model(a.model, prior)
    params = model.init(prior)
    _, inputs = timing.bench_inputs(model, a.res, a.lights, passes)
    objective, u0, data = timing._loss_data(model, params, inputs, "log")
    step = jax.jit(jax.value_and_grad(objective))
    jax.block_until_ready(step(u0, data))
    runs = 3
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(runs):
                jax.block_until_ready(step(u0, data))
        path = sorted(glob.glob(f"{d}/**/*.trace.json.gz", recursive=True))[-1]
        events = json.load(gzip.open(path))
    events = events["traceEvents"] if isinstance(events, dict) else events
    per = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(("$", "ThunkExecutor")):
            per[e["name"]] += e.get("dur", 0) / 1e3 / runs
    total = sum(per.values())
    print(f"{a.model} value_and_grad at {a.res}² × {a.lights} lights: {total:.1f} ms of kernels per step")
    for name, ms in per.most_common(a.top):
        print(f"  {ms:7.1f} ms  {100 * ms / total:4.0f} %  {name}")


if __name__ == "__main__":
    main()
