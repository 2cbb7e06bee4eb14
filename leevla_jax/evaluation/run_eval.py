"""What `python eval.py` (and train.py's final evaluation) runs: every requested suite through
the jitted evaluator, results.json / results.md, and a few mp4 videos per task."""

from __future__ import annotations

import os

from leevla_jax.evaluation import evaluator, report
from leevla_jax.evaluation import workers as eval_workers
from leevla_jax.evaluation.trained_run import LoadedRun
from leevla_jax.evaluation.protocol import EvalProtocol


def run_evaluation(
    run: LoadedRun,
    suites: list[str] | None,
    *,
    episodes: int = 50,
    seeds=(0, 1, 2),
    out_dir: str,
    videos_per_task: int = 2,
    progress: bool = True,
    heatmap_frames: int = 8,
    tasks: list[str] | None = None,
    replan_every: int | None = None,
    temporal_ensemble: float | None = None,
    workers: int = 1,
) -> dict:
    """replan_every / temporal_ensemble: the chunk execution (protocol.py; None, None = the
    LIBERO default, the whole chunk executed); checked against the run's chunk up front.
    workers > 1: each suite's episodes split over that many child processes (evaluation/workers.py)."""
    import envs

    suites = list(envs.SUITES) if suites is None else suites
    protocol = EvalProtocol(
        episodes=episodes,
        seeds=tuple(seeds),
        replan_every=replan_every,
        temporal_ensemble=temporal_ensemble,
    )
    chunk = run.model_cfg.chunk
    protocol.query_interval(chunk)  # ValueError naming the field before any env is built
    make_controller = run.controller_factory()
    outcomes = []
    for suite in suites:
        n = eval_workers.shards(episodes, workers)
        if n > 1:
            outcomes.append(
                eval_workers.evaluate_suite_in_workers(
                    run.path,
                    run.step,
                    run.weights,
                    suite,
                    evaluator.suite_tasks(suite, tasks),
                    protocol,
                    n,
                    out_dir=out_dir,
                    videos_per_task=videos_per_task,
                )
            )
            continue
        envs_list = evaluator.make_suite_envs(suite, run.model_cfg.image_size, tasks)
        outcome = evaluator.evaluate_suite(
            suite,
            make_controller,
            protocol,
            image_size=run.model_cfg.image_size,
            videos_per_task=videos_per_task,
            progress=progress,
            envs_list=envs_list,
        )
        outcomes.append(outcome)
        report.write_suite_videos(out_dir, suite, outcome.videos, range(videos_per_task))
    results = report.results_json(
        outcomes,
        protocol.to_json(chunk),
        {
            "checkpoint": {
                "path": os.path.abspath(run.path),
                "scale": run.scale,
                "step": run.step,
                "weights": run.weights,
            }
        },
    )
    report.write_results(out_dir, results, method_label(run))
    if heatmap_frames:
        write_run_heatmaps(run, os.path.join(out_dir, "heatmaps"), heatmap_frames)
    return results


def method_label(run: LoadedRun) -> str:
    """The results table's row name: the run, and which DGDP / SFFG terms its training left out
    (all four: the OFT baseline)."""
    aux = run.train_cfg.aux
    terms = (("P2P", aux.use_p2p), ("MC", aux.use_mc), ("DPP", aux.use_dpp), ("SDG", aux.use_sdg))
    off = [name for name, on in terms if not on]
    ema = ", policy EMA" if run.weights == "ema" else ""
    label = f"LEEVLA-JAX {run.scale} (step {run.step}{ema})"
    if len(off) == len(terms):
        return f"OFT baseline: {label} with P2P, MC, DPP, SDG off"
    return label + (f" without {', '.join(off)}" if off else "")


def write_run_heatmaps(run: LoadedRun, out_dir: str, frames: int) -> list[str]:
    """DGDP / relevance / cluster maps on `frames` demonstration frames of the run's data."""
    import numpy as np
    from leevla_jax.data import LiberoDataset, LoaderConfig
    from leevla_jax.evaluation.diagnostics import write_heatmaps

    data_dir = run.data.get("dir")
    paths = data_dir if isinstance(data_dir, list) else [data_dir] if data_dir else []
    if not paths or not all(os.path.exists(p) for p in paths):
        print(f"heatmaps skipped: the run's demonstrations ({data_dir!r}) are not on this machine")
        return []
    dataset = LiberoDataset(
        data_dir,
        LoaderConfig(
            chunk=run.model_cfg.chunk,
            image_size=run.model_cfg.image_size,
        ),
        stats=run.stats,
    )
    pick = np.random.default_rng(0).choice(
        dataset.num_frames, size=min(frames, dataset.num_frames), replace=False
    )
    pick = np.sort(pick)
    batch = dataset.get_batch(pick)
    if run.tokenizer_file:  # the dataset holds byte tokens; the run's backbone has its own
        texts = [dataset.instructions[dataset.demo_file[dataset.frame_demo[f]]] for f in pick]
        batch["tokens"], batch["token_mask"] = run.policy().token_table(texts)
    return write_heatmaps(
        out_dir, run.model_cfg, run.train_cfg, run.params, run.target_params, batch
    )
