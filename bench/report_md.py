"""docs/BENCHMARKS.md from a `python -m bench` report: one markdown function per section, the
headline table and the design notes.
"""

from __future__ import annotations


def _ms(t):
    return f"{t['median_ms']:.1f} ({t['min_ms']:.1f}–{t['max_ms']:.1f})"


def _rate_range(values):
    import statistics

    return f"{statistics.median(values):,.0f} ({min(values):,.0f}–{max(values):,.0f})"


def md_losses(res):
    from bench import losses as bl

    return bl.markdown(res)


def md_physics(res):
    lines = [
        f"{res['control_steps']} control steps × 10 substeps per call, median over "
        f"{res['repeats']} calls (the range of one row is not kept by `bench_physics`).",
        "",
        "| batch | MJX mjx.step | MJX env.step | native 1 thread | native 2 threads | "
        "MJX env / native 2 thr | MJX raw / native 2 thr |",
        "|---|---|---|---|---|---|---|",
    ]
    num = lambda x, f: "—" if x is None else format(x, f)  # not measured at this batch
    for r in res["rows"]:
        lines.append(
            f"| {r['batch']} | {r['mjx_raw_physics_steps_per_s']:,.0f} | "
            f"{num(r['mjx_env_physics_steps_per_s'], ',.0f')} | "
            f"{r['native_1thread_physics_steps_per_s']:,.0f} | "
            f"{r['native_2thread_physics_steps_per_s']:,.0f} | "
            f"**{num(r['mjx_env_vs_native_2thread'], '.3f')}** | {r['mjx_raw_vs_native_2thread']:.3f} |"
        )
    lines.append(
        "\nPhysics steps/s (one physics step = one `mjx.step` of one environment; "
        "an env control step is 10 of them plus IK, the task predicate and the expert "
        "tracker; `env.step` is timed at the largest batch only, its compile takes "
        "minutes here). Native: `mujoco.rollout` of the same model from the same "
        "initial states with the same controls."
    )
    return "\n".join(lines)


def md_render(res):
    lines = [
        "| scene | camera | batch | renderer frames/s | native mj_multiRay frames/s (1 thread) | "
        "renderer / native | geom-id agreement (or tie) |",
        "|---|---|---|---|---|---|---|",
    ]
    for scene, r in res.items():
        for cam, c in r["cameras"].items():
            lines.append(
                f"| {scene} | {cam} | {r['batch']} | {c['render_fps']:,.0f} | "
                f"{c['native_multiray_fps_1thread']:,.0f} | **{c['render_over_native']:.2f}×** | "
                f"{c['id_agreement_or_tie']:.5f} |"
            )
        lines.append(
            f"| {scene} | both, one call | {r['batch']} | {r['both_cameras_fps']:,.0f} (each) | | | |"
        )
    lines.append("\nMedian over the repeats (bench/render.py keeps only the median).")
    return "\n".join(lines)


def md_peer(res):
    def rate(r):
        if "steps_per_s" in r:
            return f"{r['steps_per_s']:,.1f} ({min(r['all']):,.1f}–{max(r['all']):,.1f})"
        return f"skipped: {r['skipped']}"

    rs, ours = res["robosuite"], res["ours"]
    lines = [
        "| simulator | environments | cameras (2 × 64×64) | control steps/s, summed, median (min–max) |",
        "|---|---|---|---|",
        f"| robosuite Lift | 1 | yes | {rate(rs['cameras'])} |",
        f"| robosuite Lift | 1 | no | {rate(rs['no_cameras'])} |",
    ]
    for r in ours.values():
        cams = "yes" if r["cameras"] else "no (physics only)"
        lines.append(f"| ours, goal scene | {r['batch']} (vmap) | {cams} | {rate(r)} |")
    for key, what, target in (
        ("ratio_cameras", "with cameras", 20),
        ("ratio_no_cameras", "without rendering", 2),
    ):
        if key in res:
            lines.append(
                f"\nOurs at the largest batch / robosuite, {what}: **{res[key]:.1f}×** (target ≥ {target}×)."
            )
    lines.append(
        f"\n{res['steps']} control steps × {res['repeats']} repeats per row; load average "
        f"{res['load_avg_1m_before']:.2f} before, {res['load_avg_1m_after']:.2f} after."
    )
    return "\n".join(lines)


def collect_rate_estimate(res) -> float | None:
    """Seconds for the target collection from the measured rates: compile + the env steps it
    needs (target demos × measured frames per demo × attempts per demo, over the batch's slots)
    / the measured env steps/s + its frames / the measured render rate. bench_collect's own
    linear extrapolation scales the whole measured wall time, idle slots of a tiny run included,
    so it overestimates a run that fills its slots."""
    m, e = res["measured"], res["extrapolated"]
    if (
        not m["demos"]
        or not m["physics_env_steps_per_s"]
        or m["physics_env_steps_per_s"] != m["physics_env_steps_per_s"]
    ):
        return None
    demos = e["demos_per_task"] * e["tasks"]
    frames = demos * m["frames"] / m["demos"]
    t = (
        m["compile_and_first_calls_s"]
        + frames * m["attempts"] / m["demos"] / m["physics_env_steps_per_s"]
    )
    render = m["render_frames_per_s(2 views)"]
    if render and render == render:
        t += frames / render
    return t


def md_collect(res):
    m, e = res["measured"], res["extrapolated"]
    rate = collect_rate_estimate(res)
    return "\n".join(
        [
            f"Scaled-down real collection: {len(res['tasks'])} goal task(s) × {res['episodes_per_task']} "
            f"demos at {res['image_size']}×{res['image_size']} (one run, no repeats).",
            "",
            "| measured | value |",
            "|---|---|",
            f"| total wall | {res['measured_total_s']:.1f} s |",
            f"| compile + first calls | {m['compile_and_first_calls_s']:.1f} s |",
            f"| env steps/s in the rollout (batch {m['batch']}) | {m['physics_env_steps_per_s']:,.1f} |",
            f"| render frames/s (2 views) | {m['render_frames_per_s(2 views)']:,.1f} |",
            f"| expert success | {m['expert_success_rate']:.2f} ({m['demos']} demos, {m['attempts']} attempts) |",
            f"| extrapolated linearly (bench_collect: compile + rest × demos ratio): {e['tasks']} "
            f"tasks × {e['demos_per_task']} demos | {e['total_s'] / 60:.1f} min (target ≤ 10 min) |",
            f"| **estimated from the rates** (compile + frames × attempts/demo / env steps/s + "
            f"frames / render rate{'' if m['render_frames_per_s(2 views)'] == m['render_frames_per_s(2 views)'] else '; no render rate measured: rendering not included'}) "
            f"| **{rate / 60:.1f} min** |"
            if rate
            else "| rate-based estimate | n/a |",
        ]
    )


def md_loader(res, train):
    lines = [
        f"Synthetic dataset: {res['dataset']['tasks']} tasks × {res['dataset']['demos_per_task']} "
        f"demos, {res['dataset'].get('frames', '?')} frames at {res['dataset']['image']}×"
        f"{res['dataset']['image']}; batch {res['batch']}, chunk {res['chunk']}.",
        "",
        "| mode | batches/s, median (min–max) |",
        "|---|---|",
    ]
    for k, r in res["results"].items():
        lines.append(f"| {k} | {_rate_range(r['all'])} |")
    if train and "full" in train and train["full"]["batch_size"] == res["batch"]:
        step_ms = train["full"]["jax"]["median_ms"]
        best = res["results"].get("memory", next(iter(res["results"].values())))
        lines.append(
            f"\nLoader (memory mode, random frames) / JAX train step (full loss, batch "
            f"{res['batch']}, {step_ms:.0f} ms) = **{best['batches_per_s'] * step_ms / 1e3:,.0f}×** "
            "(batches delivered per train step; target ≫ 1)."
        )
    return "\n".join(lines)


def md_train(res):
    from bench import torch_train_step as bt

    text = bt.markdown(res)
    chk = "; ".join(
        f"{v}: JAX {r['first_step_loss']['jax']:.5f} / torch {r['first_step_loss']['torch']:.5f}"
        for v, r in res.items()
    )
    return text + f"\n\nFirst-step loss on the same parameters and batch (same model check): {chk}."


def md_eval(res):
    from bench import eval as bev

    return bev.markdown(res)


def md_curves(res, plot):
    if "skipped" in res:
        return f"Skipped: {res['skipped']}."
    first, last = res["first"], res["last10_mean"]
    lines = [
        f"`{res['path']}`: {res['points']} logged points up to step {res['steps']}.",
        "",
        "| loss | first logged | mean of the last 10 logged |",
        "|---|---|---|",
    ]
    for k in first:
        if first[k] is not None:
            lines.append(f"| {k} | {first[k]:.3f} | {last.get(k, float('nan')):.3f} |")
    if plot:
        lines.append(f"\n![loss curves]({plot})")
    return "\n".join(lines)


def markdown(report) -> str:
    m = report["machine"]
    v = m["versions"]
    la0, la1 = report["load_before"], report["load_after"]
    out = [
        "# Benchmarks (`python -m bench`)",
        "",
        "Written by `bench/run_all.py`; design notes at the end. Each figure is a median "
        "(min–max) over repeats unless a row says otherwise; each ratio compares two measurements "
        "of the same run. The machine is shared: absolute times move with the load average "
        "(recorded below), the same-run ratios much less.",
        "",
        f"- Command: `{report['command']}` ({report['mode']} mode)",
        f"- Date (UTC): {report['started']} → {report['finished']} ({report['wall_s'] / 60:.1f} min)",
        f"- Machine: {m['cpu']}, {m['cpu_count']} CPUs, {m['mem_gib']:.0f} GiB, {m['platform']}; "
        f"JAX devices {', '.join(m['jax_devices'])}",
        f"- Load average (1/5/15 min) before: {la0[0]:.2f} / {la0[1]:.2f} / {la0[2]:.2f}; after: "
        f"{la1[0]:.2f} / {la1[1]:.2f} / {la1[2]:.2f}",
        f"- XLA_FLAGS: `{m['xla_flags']}` (SPEC §9; collection and eval.py run with it, train.py trains without it: envs/xla.py)",
        "- Versions: " + ", ".join(f"{k} {val}" for k, val in v.items()),
    ]
    if report.get("merged_into"):
        out += [
            f"- Merged (`--merge`): this run re-measured {', '.join(report['remeasured'])} "
            f"into the run of {report['merged_into']}; each section's line says which run "
            "measured it. Headline ratios that combine two sections (loader / train step) "
            "are only same-run where both sections were."
        ]
    if report["mode"] == "quick":
        out += [
            "",
            "> **Quick mode**: tiny shapes and few repeats, a smoke test of the benchmark "
            "machinery. Do not quote these numbers.",
        ]
    res = report["results"]
    titles = {
        "losses": "Loss library (bench/losses.py)",
        "physics": "Physics: MJX vs native MuJoCo (bench/envs.py)",
        "render": "Renderer vs native ray casting (bench/render.py)",
        "peer": "Our scene vs robosuite, LIBERO's simulator (bench/robosuite_peer.py)",
        "collect": "Data collection (bench/data.py collect)",
        "loader": "Data loader vs train step (bench/data.py loader)",
        "train": "Train step: JAX vs PyTorch eager (bench/torch_train_step.py)",
        "eval": "Closed-loop evaluation: jitted vs Python loop (bench/eval.py)",
        "curves": "Loss curves of a mini run",
    }
    summary = headline(res)
    if summary:
        out += [
            "",
            "## Headline ratios (same run)",
            "",
            "| comparison | measured | target |",
            "|---|---|---|",
        ] + summary
    for sec in report["sections"]:
        wall = report["section_s"].get(sec)
        who = report.get("section_runs", {}).get(sec) if report.get("merged_into") else None
        when = (
            f" Measured {who['started']} UTC by `{who['command']}`, load before "
            f"{who['load_before'][0]:.2f}."
            if who
            else ""
        )
        out += ["", f"## {titles[sec]}", ""] + (
            [f"Section wall time: {wall:.0f} s.{when}", ""] if wall is not None else []
        )
        r = res.get(sec)
        if r is None:
            out.append("Not run (yet).")
            continue
        if "error" in r:
            out.append(f"**Failed**: `{r['error']}`")
            continue
        if sec == "physics":
            out.append(md_physics(r))
            if report["plots"].get("physics"):
                out.append(f"\n![physics throughput vs batch]({report['plots']['physics']})")
        elif sec == "loader":
            out.append(
                md_loader(
                    r, res.get("train") if "error" not in res.get("train", {"error": 1}) else None
                )
            )
        elif sec == "curves":
            out.append(md_curves(r, report["plots"].get("curves")))
        else:
            out.append(
                {
                    "losses": md_losses,
                    "render": md_render,
                    "peer": md_peer,
                    "collect": md_collect,
                    "train": md_train,
                    "eval": md_eval,
                }[sec](r)
            )
    out += ["", DESIGN]
    return "\n".join(out) + "\n"


def section_ok(res, sec):
    r = res.get(sec)
    return isinstance(r, dict) and "error" not in r and "skipped" not in r


def headline(res) -> list[str]:
    rows = []
    if section_ok(res, "losses"):
        for name, r in res["losses"].items():
            q = r["ratios"]
            rows.append(
                f"| MC fwd+bwd / its matmul floor (`{name}` shape) | "
                f"{q['mc_fwd_bwd_over_floor']:.2f}× | ≤ 1.5× |"
            )
            rows.append(
                f"| scikit-learn KMeans / our k-means (`{name}`) | "
                f"{q['sklearn_over_ours_kmeans']:.2f}× | > 1 |"
            )
    if section_ok(res, "physics"):
        r = max(res["physics"]["rows"], key=lambda r: r["batch"])
        if r["mjx_env_vs_native_2thread"] is not None:
            rows.append(
                f"| MJX env.step / native rollout 2 threads (batch {r['batch']}) | "
                f"{r['mjx_env_vs_native_2thread']:.3f} | ≥ 0.25 |"
            )
    if section_ok(res, "render"):
        for scene, r in res["render"].items():
            for cam, c in r["cameras"].items():
                rows.append(
                    f"| renderer / native mj_multiRay, {cam} (batch {r['batch']}) | "
                    f"{c['render_over_native']:.2f}× ({c['render_fps']:,.0f} frames/s) | ≥ 1,000 frames/s |"
                )
    if section_ok(res, "collect"):
        rate = collect_rate_estimate(res["collect"])
        rows.append(
            f"| collection, goal 10 × 50 demos (estimated from a scaled-down run) | "
            f"{res['collect']['extrapolated']['total_s'] / 60:.1f} min linear, "
            f"{rate / 60 if rate else float('nan'):.1f} min from the rates | ≤ 10 min |"
        )
    if section_ok(res, "loader") and section_ok(res, "train") and "full" in res["train"]:
        lr = res["loader"]["results"].get("memory")
        if lr and res["train"]["full"]["batch_size"] == res["loader"]["batch"]:
            rows.append(
                f"| loader batches per train step (batch {res['loader']['batch']}) | "
                f"{lr['batches_per_s'] * res['train']['full']['jax']['median_ms'] / 1e3:,.0f}× | ≫ 1 |"
            )
    if section_ok(res, "train"):
        for v, r in res["train"].items():
            rows.append(
                f"| PyTorch eager / JAX train step, {v} (`{r['scale']}`, batch {r['batch_size']}, "
                f"torch's faster thread count: {r['torch_threads']}) | "
                f"{r['torch_over_jax']:.2f}× | none set (> 1: JAX faster) |"
            )
    if section_ok(res, "eval"):
        r = res["eval"]
        rows.append(
            f"| jitted / Python-loop evaluator (episodes/min) | {r['jitted_over_python']:.1f}× | ≥ 5× |"
        )
        rows.append(
            f"| one full goal suite, 500 episodes | {r['full_suite_s'] / 60:.1f} min "
            f"({'measured' if 'full_suite_measured_s' in r else 'extrapolated'}) | ≤ 15 min |"
        )
    return rows


DESIGN = """## How the benchmarks are built (design notes)

- One entry point, `python -m bench` (`bench/__main__.py` → `bench/run_all.py`, the driver;
  `bench/sections.py` the runners, `bench/plots.py`, `bench/report_md.py` this text), calls the
  functions of the individual bench scripts in one process: `bench/losses.py:bench_shape`,
  `bench/envs.py:bench_physics`, `bench/render.py:main`, `bench/data.py:bench_collect` /
  `bench_loader`, `bench/eval.py:bench_eval`; the train section runs
  `bench/torch_train_step.py` in its own process. Each script keeps its own CLI. The XLA flag of
  SPEC §9 is set before JAX starts, as in collection and `eval.py`; the train section runs
  without it and on the scale's CPU devices, as `train.py` trains, so every JAX figure is
  measured the way the project runs it.
- Raw results (every repeat) are written to `bench/results/results.json` (or `--out-dir`);
  the plots next to it.
- Compile time is excluded from step medians and reported separately where it matters.
- Train step vs PyTorch: the PyTorch side is the parity mirror (`tests/torch_mirror`, imported
  by path), a functional eager implementation checked against this code's golden vectors, fed
  the JAX model's initial parameters and the same batch (the first-step losses are printed as
  a same-model check). Augmentation is off on both sides (the mirror has none). The mirror
  follows SPEC §2's one-sample loss functions with Python loops over the batch (k-means++
  seeding has inner loops over clusters and trials): the `full` ratio measures that eager
  reference as written, the `action-only` ratio (no per-sample code on either side) measures
  the model itself. torch is timed with 1 intra-op thread and with its default (2): on the
  loaded shared machine the 2-thread OpenMP team was 10-100x slower than one thread (its
  threads wait for each other whenever one is descheduled), so the headline takes torch's
  faster setting, to not flatter JAX.
- Evaluation: both evaluators run the whole horizon of every episode (success is latched, not a
  stopping condition), so the cost does not depend on the policy's weights: by default a `mini`
  policy with fresh parameters is timed (`--checkpoint RUN_DIR` for a trained one). The Python
  loop is slow and runs only a few episodes (optionally truncated with `--py-steps`, then
  extrapolated per episode-step); the full suite is extrapolated from the warm batch time
  (every batch has the same padded shape) unless `--full-suite` runs it.
- Not timed asserts: the tests (`tests/test_bench.py`) only check that the machinery produces a
  well-formed table."""
