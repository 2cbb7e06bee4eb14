"""Our scene against robosuite, the simulator LIBERO is built on (issue 19, req. 4).

    python -m bench.robosuite_peer [--robosuite-python .venv-robosuite/bin/python]
                                   [--steps 40] [--repeats 3] [--batches 1 128] [--json OUT]

robosuite runs in its own environment (robosuite 1.5.2 needs mujoco 3.3.7; with mujoco 4 it
fails an assertion in `get_joint_qpos_addr`, SPEC §9):

    python -m venv .venv-robosuite
    .venv-robosuite/bin/pip install robosuite==1.5.2 mujoco==3.3.7

headless with MUJOCO_GL=egl (Mesa llvmpipe: software rasterisation on a CPU machine). Without
that interpreter or without robosuite in it the peer rows are skipped with a message and our rows
are still measured.

One run measures, in control steps per second (medians over `--repeats` of `--steps` steps):
- robosuite Lift (Panda, its default OSC_POSE controller, control_freq 20), one environment,
  random actions, with the two 64x64 cameras (agentview, robot0_eye_in_hand) and without cameras
  (`reset` is outside the timing: it rebuilds the model and the GL context);
- our goal scene (its first task), `env.step` on the expert's action (IK, substeps, predicate,
  expert tracker), with both 64x64 cameras rendered and without, under `jax.vmap` at each
  `--batches` size; steps/s summed over the environments of the batch (compile excluded).

Ratios: ours at the largest batch with cameras / robosuite with cameras (issue 19's target
>= 20x) and without rendering / robosuite without cameras (target >= 2x).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import textwrap
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs.xla import set_mjx_flag  # noqa: E402  (SPEC §9: before JAX starts its backend)

set_mjx_flag()

import jax  # noqa: E402

import envs  # noqa: E402
from envs import batching  # noqa: E402
from leevla_jax import fileio  # noqa: E402

DEFAULT_PEER_PYTHON = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".venv-robosuite", "bin", "python"
)

# Runs in the robosuite interpreter: one JSON line on stdout.
_PEER = textwrap.dedent("""
    import json, statistics, sys, time
    import numpy as np
    import robosuite
    cams, steps, repeats = sys.argv[1] == "1", int(sys.argv[2]), int(sys.argv[3])
    env = robosuite.make(
        "Lift", robots="Panda", has_renderer=False, has_offscreen_renderer=cams,
        use_camera_obs=cams, camera_names=["agentview", "robot0_eye_in_hand"],
        camera_heights=64, camera_widths=64, control_freq=20, horizon=10**6, ignore_done=True)
    t0 = time.perf_counter()
    env.reset()
    reset_s = time.perf_counter() - t0
    low, high = env.action_spec
    rng = np.random.default_rng(0)
    obs = env.step(rng.uniform(low, high))[0]  # first step: lazy initialisation
    images = {k: float(obs[k].std()) for k in ("agentview_image", "robot0_eye_in_hand_image")
              if k in obs}
    if cams and (len(images) != 2 or min(images.values()) == 0):
        sys.exit(f"camera observations missing or blank: {images}")
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(rng.uniform(low, high))
        rates.append(steps / (time.perf_counter() - t0))
    print(json.dumps({"steps_per_s": statistics.median(rates), "all": rates, "reset_s": reset_s,
                      "image_std": images, "robosuite": robosuite.__version__}))
""")


def peer(python: str, cameras: bool, steps: int, repeats: int) -> dict:
    """robosuite Lift in `python` (its own venv): {"steps_per_s", ...} or {"skipped": why}."""
    if not os.path.isfile(python):
        return {"skipped": f"no robosuite interpreter at {python} (see this module's docstring)"}
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env.pop("XLA_FLAGS", None)
    cmd = [python, "-c", _PEER, "1" if cameras else "0", str(steps), str(repeats)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"skipped": f"robosuite run failed (exit code {proc.returncode}): {tail}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def ours(batch: int, render: bool, steps: int, repeats: int) -> dict:
    """Control steps/s of the goal scene's env.step (expert actions), summed over the batch."""
    env = envs.make(envs.SUITES["goal"][0], image_size=64, render=render)
    keys = jax.random.split(jax.random.key(0), batch)
    states = jax.jit(jax.vmap(env.reset))(keys)

    def run(state, key):
        def body(s, k):
            return env.step(s, env.expert_action(s, k)), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    run_j = jax.jit(batching.chunked_vmap(run))
    t0 = time.perf_counter()
    states = jax.block_until_ready(run_j(states, keys))
    compile_s = time.perf_counter() - t0
    rates = []
    for r in range(repeats):
        t0 = time.perf_counter()
        states = jax.block_until_ready(
            run_j(states, jax.random.split(jax.random.key(r + 1), batch))
        )
        rates.append(batch * steps / (time.perf_counter() - t0))
    return {"steps_per_s": statistics.median(rates), "all": rates, "first_call_s": compile_s}


def measure(python: str, steps: int, repeats: int, batches) -> dict:
    """Both sides in one run (module docstring) -> JSON-able dict with the two ratios."""
    out = {"load_avg_1m_before": os.getloadavg()[0], "steps": steps, "repeats": repeats}
    out["robosuite"] = {
        "cameras": peer(python, True, steps, repeats),
        "no_cameras": peer(python, False, steps, repeats),
    }
    out["ours"] = {
        f"batch{b}_{'cameras' if render else 'no_render'}": dict(
            ours(b, render, steps, repeats), batch=b, cameras=render
        )
        for b in batches
        for render in (True, False)
    }
    big = max(batches)
    for ours_key, peer_key in (
        (f"batch{big}_cameras", "cameras"),
        (f"batch{big}_no_render", "no_cameras"),
    ):
        rs = out["robosuite"][peer_key]
        if "steps_per_s" in rs:
            out[f"ratio_{peer_key}"] = out["ours"][ours_key]["steps_per_s"] / rs["steps_per_s"]
    out["load_avg_1m_after"] = os.getloadavg()[0]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--robosuite-python", default=DEFAULT_PEER_PYTHON)
    p.add_argument("--steps", type=int, default=40, help="control steps per timed repeat")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 128])
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    out = measure(args.robosuite_python, args.steps, args.repeats, args.batches)
    for side in ("robosuite", "ours"):
        for k, v in out[side].items():
            rate = (
                f"{v['steps_per_s']:8.1f} control steps/s" if "steps_per_s" in v else v["skipped"]
            )
            print(f"{side:9s} {k:22s} {rate}")
    for k in ("ratio_cameras", "ratio_no_cameras"):
        if k in out:
            print(f"{k}: {out[k]:.1f}x")
    if args.json:
        fileio.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
