"""Train LEEVLA end to end: `python train.py --scale mini`.

On a fresh machine this one command collects the demonstrations it needs (cached under --data),
computes normalization statistics, trains with a progress bar, writes the run folder
(training/run_dir.py: config, stats, metrics, TensorBoard, orbax checkpoints) and finishes with
a short batched closed-loop evaluation whose success table it prints.

Collection and the final evaluation step MJX physics, which needs an XLA CPU flag that slows
dense training (envs/xla.py, SPEC §9): they run as subprocesses (`python -m envs.collect`,
`eval.py`) with the flag, and this process trains without it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

# Demonstrations and the final evaluation per scale: (demos per task, eval episodes per task).
COLLECT_BATCH = 64
DATA_DEFAULTS = {"tiny": (2, 1), "mini": (50, 10), "mini-paper": (50, 10), "large-paper": (50, 10)}
HERE = os.path.dirname(os.path.abspath(__file__))


def parse_args(argv=None):
    from leevla_jax.config import ABLATION_FLAGS, SCALES
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # Defaults are None where a resumed run takes the value from its config.json: a flag the
    # user did not give must not be told apart from one that repeats the scale default.
    p.add_argument("--scale", default=None, choices=sorted(SCALES), help="default mini")
    p.add_argument("--suite", default=None, help="suite to train on (or 'all'; default goal)")
    p.add_argument("--tasks", default=None, help="comma-separated subset of the suite's tasks")
    p.add_argument("--data", default=None, help="demonstration cache (LIBERO-layout HDF5; "
                                                "default data)")
    p.add_argument("--out", default=None, help="run folder (default runs/<scale>-<time>)")
    p.add_argument("--resume", nargs="?", const=True, default=False, metavar="RUN",
                   help="continue the run in RUN (or --out) with the config of its config.json")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--lr", type=float, default=None, help="peak learning rate")
    p.add_argument("--model-config", default=None,
                   help="JSON file of a ModelConfig (e.g. the 'model' entry of a run's "
                        "config.json) replacing the scale's model (design searches)")
    p.add_argument("--save-every", type=int, default=None)
    p.add_argument("--demos", type=int, default=None, help="demonstrations per task to collect")
    p.add_argument("--eval-episodes", type=int, default=None, help="0 skips the final evaluation")
    for name in ABLATION_FLAGS:
        p.add_argument(f"--no-{name}", action="store_true", help=f"ablation: switch {name} off")
    p.add_argument("--coordinator", default=None, help="multi-host: coordinator HOST:PORT")
    p.add_argument("--num-processes", type=int, default=1)
    p.add_argument("--process-id", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--mesh", default="auto", choices=["auto", "single", "data", "fsdp"],
                   help="device mesh: auto = data parallel over all devices when there are "
                        "several; fsdp = parameters and optimizer state sharded "
                        "(training/sharding.py)")
    p.add_argument("--fsdp", type=int, default=None,
                   help="with --mesh fsdp: devices per FSDP group (default all; the rest data "
                        "parallel)")
    p.add_argument("--backbone", default=None,
                   help="Hugging Face folder of a Qwen2/Llama model (config.json, *.safetensors, "
                        "tokenizer.json) to start the backbone from (docs/PRETRAINED.md)")
    p.add_argument("--vision", default=None,
                   help="comma-separated HF folders of DINOv2/SigLIP towers, fused channel-wise")
    p.add_argument("--lora-rank", type=int, default=0,
                   help="LoRA rank on the backbone's projections (0 = off; OpenVLA-OFT used 32)")
    args = p.parse_args(argv)
    if isinstance(args.resume, str):  # --resume RUN
        if args.out is not None and os.path.abspath(args.out) != os.path.abspath(args.resume):
            p.error(f"--resume {args.resume} and --out {args.out} name different run folders")
        args.out, args.resume = args.resume, True
    return args


def init_distributed(args) -> None:
    if args.num_processes > 1:
        import jax
        if args.coordinator is None:
            raise SystemExit("--num-processes > 1 needs --coordinator HOST:PORT")
        if jax.devices()[0].platform == "cpu":
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything a run's result depends on: what config.json records and --resume restores."""
    scale: str
    model: object  # ModelConfig
    train: object  # TrainConfig
    data_root: str
    suite: str
    tasks: tuple[str, ...] | None
    demos: int
    eval_episodes: int
    backbone: str | None = None
    vision: tuple[str, ...] = ()
    lora_rank: int = 0


# Fields that may differ on --resume (accepted, recorded in config.json's "resumes"): they
# change how long the run goes on, how often it saves / logs and the final evaluation, not the
# steps already taken. Every other given flag must agree with config.json.
RESUMABLE = ("train.steps", "train.save_every", "train.keep_checkpoints", "train.log_every",
             "eval.episodes")


def given_fields(args) -> dict:
    """{config field: value} of the flags given on the command line (ablations: False)."""
    from leevla_jax.config import ABLATION_FLAGS
    out = {}
    for flag, field, conv in (
            ("scale", "scale", str), ("suite", "data.suite", str),
            ("tasks", "data.tasks", lambda v: tuple(v.split(","))),
            ("data", "data.root", os.path.abspath), ("demos", "data.demos_per_task", int),
            ("steps", "train.steps", int), ("batch_size", "train.batch_size", int),
            ("seed", "train.seed", int), ("lr", "train.lr", float),
            ("save_every", "train.save_every", int), ("eval_episodes", "eval.episodes", int),
            ("backbone", "pretrained.backbone", os.path.abspath),
            ("vision", "pretrained.vision",
             lambda v: tuple(os.path.abspath(x) for x in v.split(","))),
            ("lora_rank", "pretrained.lora_rank", int)):
        if getattr(args, flag) is not None and not (flag == "lora_rank" and args.lora_rank == 0):
            out[field] = conv(getattr(args, flag))
    for name in ABLATION_FLAGS:
        if getattr(args, f"no_{name}"):
            out["train.reorder" if name == "reorder" else f"train.use_{name}"] = False
    return out


FLAG_OF = {"scale": "--scale", "data.suite": "--suite", "data.tasks": "--tasks",
           "data.root": "--data", "data.demos_per_task": "--demos", "train.steps": "--steps",
           "train.batch_size": "--batch-size", "train.seed": "--seed", "train.lr": "--lr",
           "train.save_every": "--save-every", "eval.episodes": "--eval-episodes",
           "pretrained.backbone": "--backbone", "pretrained.vision": "--vision",
           "pretrained.lora_rank": "--lora-rank", "model": "--model-config"}


class UsageError(ValueError):
    """A bad flag, config or input file: train.py prints it as one line and exits with 2."""


# (field, flag, test, allowed range): checked before anything is collected, compiled or written.
CHECKS = (
    ("train.steps", "--steps", lambda v: v >= 1, ">= 1"),
    ("train.batch_size", "--batch-size", lambda v: v >= 1, ">= 1"),
    ("train.save_every", "--save-every", lambda v: v >= 1, ">= 1"),
    ("train.keep_checkpoints", "--train.keep-checkpoints", lambda v: v >= 1, ">= 1"),
    ("train.log_every", "--train.log-every", lambda v: v >= 1, ">= 1"),
    ("train.lr", "--lr", lambda v: v > 0, "> 0"),
    ("train.warmup_steps", "--train.warmup-steps", lambda v: v >= 0, ">= 0"),
    ("data.demos_per_task", "--demos", lambda v: v >= 1, ">= 1"),
    ("eval.episodes", "--eval-episodes", lambda v: v >= 0, ">= 0 (0 skips the evaluation)"),
    ("pretrained.lora_rank", "--lora-rank", lambda v: v >= 0, ">= 0 (0 = off)"),
)


def check_spec(spec: RunSpec, process_count: int = 1) -> None:
    """Raises UsageError naming the first flag outside its range, or an unknown suite / task."""
    import envs
    values = {"data.demos_per_task": spec.demos, "eval.episodes": spec.eval_episodes,
              "pretrained.lora_rank": spec.lora_rank,
              **{f"train.{f.name}": getattr(spec.train, f.name)
                 for f in dataclasses.fields(spec.train)}}
    for field, flag, ok, allowed in CHECKS:
        if not ok(values[field]):
            raise UsageError(f"{flag} {values[field]}: must be {allowed}")
    if spec.suite != "all" and spec.suite not in envs.SUITES:
        raise UsageError(f"--suite {spec.suite!r}: no such suite; valid: "
                         f"{', '.join(envs.SUITES)} or 'all'")
    known = [t for s in (envs.SUITES if spec.suite == "all" else [spec.suite])
             for t in envs.SUITES[s]]
    unknown = [t for t in spec.tasks or () if t not in known]
    if unknown:
        raise UsageError(f"--tasks: {', '.join(unknown)} not in suite {spec.suite!r}; valid: "
                         f"{', '.join(known)}")
    if spec.train.batch_size % process_count:
        raise UsageError(f"--batch-size {spec.train.batch_size}: must be a multiple of the "
                         f"{process_count} processes")


def check_data_folder(spec: RunSpec, image_size: int) -> None:
    """Before collection: every .hdf5 in the suite folder(s) that is not one of the suite's task
    files (those collection validates and recollects) must be a readable dataset, or the loader
    would fail on it after collection. Metadata only: cheap."""
    if spec.tasks:
        return  # the loader reads only the task files
    import envs
    from leevla_jax.data.libero_hdf5 import DatasetError, inspect_task_file
    for suite in (envs.SUITES if spec.suite == "all" else [spec.suite]):
        folder = os.path.join(spec.data_root, f"{image_size}px", suite)
        if not os.path.isdir(folder):
            continue
        expected = {f"{t}_demo.hdf5" for t in envs.SUITES[suite]}
        for name in sorted(os.listdir(folder)):
            if name.endswith(".hdf5") and not name.startswith(".") and name not in expected:
                try:
                    inspect_task_file(os.path.join(folder, name))
                except DatasetError as e:
                    raise UsageError(f"{e} (not a task file of suite {suite!r}: move it out of "
                                     f"{folder})") from e


def build_spec(args) -> RunSpec:
    """The spec of a new run: the scale's defaults, then the flags."""
    from leevla_jax.config import ABLATION_FLAGS, TRAIN_DEFAULTS, get_scale, with_ablations
    from leevla_jax.config import model_config_from_file
    scale = args.scale or "mini"
    model_cfg = get_scale(scale)
    if args.model_config:
        try:
            model_cfg = model_config_from_file(args.model_config)
        except (OSError, ValueError) as e:
            raise UsageError(f"--model-config {args.model_config}: {e}")
    train_cfg = TRAIN_DEFAULTS[scale]
    overrides = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size),
                                   ("seed", args.seed), ("save_every", args.save_every),
                                   ("lr", args.lr)) if v is not None}
    train_cfg = dataclasses.replace(train_cfg, **overrides)
    train_cfg = with_ablations(train_cfg, [n for n in ABLATION_FLAGS if getattr(args, f"no_{n}")])
    demos, eval_episodes = DATA_DEFAULTS[scale]
    given = given_fields(args)
    return RunSpec(scale=scale, model=model_cfg, train=train_cfg,
                   data_root=os.path.abspath(args.data or "data"), suite=args.suite or "goal",
                   tasks=given.get("data.tasks"), demos=given.get("data.demos_per_task", demos),
                   eval_episodes=given.get("eval.episodes", eval_episodes),
                   backbone=given.get("pretrained.backbone"),
                   vision=given.get("pretrained.vision", ()),
                   lora_rank=given.get("pretrained.lora_rank", 0))


def build_configs(args):
    """(ModelConfig, TrainConfig) of a new run from the flags (bench / tools use this)."""
    spec = build_spec(args)
    return spec.model, spec.train


def spec_to_json(spec: RunSpec, dataset_info: dict) -> dict:
    from leevla_jax.config import config_to_dict
    out = {"scale": spec.scale, "model": config_to_dict(spec.model),
           "train": config_to_dict(spec.train),
           "data": {"root": spec.data_root, "suite": spec.suite,
                    "tasks": list(spec.tasks) if spec.tasks else None,
                    "demos_per_task": spec.demos, **dataset_info},
           "eval": {"episodes": spec.eval_episodes}}
    if spec.backbone or spec.vision or spec.lora_rank:
        out["pretrained"] = {"backbone": spec.backbone, "vision": list(spec.vision),
                             "lora_rank": spec.lora_rank}
    return out


def _recorded_data(data: dict, image_size: int) -> tuple[str, tuple[str, ...] | None]:
    """(data root, tasks) of a config.json "data" entry. Entries written before "root" and
    "tasks" were recorded have only "dir": ROOT/<px>/<suite> (or ROOT/<px> for 'all'), or the
    list of task files ROOT/<px>/<suite>/<task>_demo.hdf5 of a --tasks run."""
    if "root" in data:
        return data["root"], tuple(data["tasks"]) if data.get("tasks") else None
    d = data["dir"]
    if isinstance(d, list):
        tasks = tuple(os.path.basename(f)[:-len("_demo.hdf5")] for f in d)
        return os.path.dirname(os.path.dirname(os.path.dirname(d[0]))), tasks
    up = 1 if data.get("suite") == "all" else 2
    for _ in range(up):
        d = os.path.dirname(d)
    return d, None


def resume_spec(args, out: str) -> tuple[RunSpec, dict, dict]:
    """The spec of the run in OUT (its config.json) with the accepted changes of the flags.
    -> (spec, raw config.json, {field: [old, new]} of the changes). A flag that contradicts
    config.json raises run_dir.RunDirError naming the field."""
    from leevla_jax.config import config_to_dict, model_config_from_file
    from leevla_jax.training import run_dir
    raw, model_cfg, train_cfg = run_dir.load_config(out)
    try:
        root, tasks = _recorded_data(raw["data"], model_cfg.image_size)
        # Runs written before the pretrained sources were recorded: the flags are the record.
        pre = raw.get("pretrained") or {
            "backbone": args.backbone and os.path.abspath(args.backbone),
            "vision": [os.path.abspath(v) for v in args.vision.split(",")] if args.vision else [],
            "lora_rank": args.lora_rank or 0}
        recorded = {"scale": raw["scale"], "data.suite": raw["data"]["suite"], "data.tasks": tasks,
                    "data.root": root, "data.demos_per_task": raw["data"]["demos_per_task"],
                    "eval.episodes": raw.get("eval", {}).get("episodes",
                                                             DATA_DEFAULTS[raw["scale"]][1]),
                    "pretrained.backbone": pre.get("backbone"),
                    "pretrained.vision": tuple(pre.get("vision", ())),
                    "pretrained.lora_rank": pre.get("lora_rank", 0),
                    "model": raw["model"]}
    except (KeyError, TypeError, IndexError) as e:
        raise run_dir.RunDirError(f"{out}/{run_dir.CONFIG}: cannot resume from it, "
                                  f"entry {e} is missing or malformed")
    recorded.update({f"train.{k}": v for k, v in config_to_dict(train_cfg).items()})
    given = given_fields(args)
    if args.model_config:
        try:
            given["model"] = config_to_dict(model_config_from_file(args.model_config))
        except (OSError, ValueError) as e:
            raise run_dir.RunDirError(f"--model-config {args.model_config}: {e}")
    changes = {}
    for field, value in given.items():
        old = recorded.get(field)
        if value == old or (isinstance(old, list) and tuple(old) == value):
            continue
        if field not in RESUMABLE:
            shown = "the recorded model" if field == "model" else f"{field} = {old!r}"
            raise run_dir.RunDirError(
                f"--resume {out}: {FLAG_OF.get(field, field)} {value!r} contradicts {shown} in "
                f"{run_dir.CONFIG}; drop the flag (the run keeps its config) or start a new "
                f"--out. May change on resume: "
                f"{', '.join(FLAG_OF.get(f, f) for f in RESUMABLE if f in FLAG_OF)}")
        changes[field] = [old, value]
    train_updates = {f[len("train."):]: v for f, (_, v) in changes.items() if f.startswith("train.")}
    spec = RunSpec(scale=raw["scale"], model=model_cfg,
                   train=dataclasses.replace(train_cfg, **train_updates), data_root=root,
                   suite=recorded["data.suite"], tasks=tasks,
                   demos=recorded["data.demos_per_task"],
                   eval_episodes=given.get("eval.episodes", recorded["eval.episodes"]),
                   backbone=recorded["pretrained.backbone"], vision=recorded["pretrained.vision"],
                   lora_rank=recorded["pretrained.lora_rank"])
    return spec, raw, changes


def run_mjx_subprocess(cmd: list[str]) -> int:
    """Run a physics phase (collection, evaluation) in its own process, with the MJX flag."""
    from envs.xla import with_mjx_flag
    return subprocess.run([sys.executable, *cmd], env=with_mjx_flag(os.environ), cwd=HERE).returncode


def cached_data(spec: RunSpec, image_size: int):
    """The task files if every one of them is already complete in the cache (the check
    `python -m envs.collect` makes before skipping a task), else None. Saves starting the
    collection process (MJX import and model build) when nothing is to be collected."""
    import envs
    from envs import tasks as env_tasks
    from envs.collect import _incomplete_reason, task_file_name
    folder = os.path.join(spec.data_root, f"{image_size}px")
    suites = list(envs.SUITES) if spec.suite == "all" else [spec.suite]
    paths = [os.path.join(folder, s, task_file_name(t)) for s in suites for t in envs.SUITES[s]
             if spec.tasks is None or t in spec.tasks]
    for path, task in zip(paths, [t for s in suites for t in envs.SUITES[s]
                                  if spec.tasks is None or t in spec.tasks]):
        if _incomplete_reason(path, spec.demos, image_size,
                              env_tasks.TASKS[task].instruction) is not None:
            return None
    print(f"data: all {len(paths)} task files complete in {folder}", flush=True)
    if spec.tasks:
        return paths
    return os.path.join(folder, spec.suite) if spec.suite != "all" else folder


def collect_data(spec: RunSpec, image_size: int):
    """`python -m envs.collect` into DATA/<size>px/<suite>/ (complete task files are reused);
    -> the suite folder, or the task files with --tasks."""
    folder = os.path.join(spec.data_root, f"{image_size}px")
    tasks, demos = spec.tasks, spec.demos
    with tempfile.TemporaryDirectory() as tmp:
        summary_path = os.path.join(tmp, "summary.json")
        # 64 envs per vmapped call: a 128-env collection hung here in JAX's batched LAPACK
        # kernels (the SPEC §9 deadlock), 64 has not.
        cmd = ["-m", "envs.collect", "--suite", spec.suite, "--episodes", str(demos), "--out",
               folder, "--seed", "0", "--image-size", str(image_size), "--batch",
               str(COLLECT_BATCH), "--summary-json", summary_path] + (["--tasks", *tasks] if tasks else [])
        rc = run_mjx_subprocess(cmd)
        if not os.path.isfile(summary_path):
            raise SystemExit(f"train.py: collection failed (exit code {rc}); see its output above")
        with open(summary_path) as f:
            summary = json.load(f)
    if summary["incomplete"]:
        raise SystemExit(f"train.py: collection fell short of {demos} successful demos for "
                         f"{summary['incomplete']}; not training on a partial suite")
    if tasks:
        return [t["path"] for t in summary["tasks"]]
    return os.path.join(folder, spec.suite) if spec.suite != "all" else folder


def make_batches(dataset, batch_size: int, seed: int, process_index: int, process_count: int):
    """step -> batch: a seeded draw of frames per step, so a resumed run sees the same batches.
    Each process takes its slice of the global batch (multi-host data parallelism)."""
    import numpy as np
    local = batch_size // process_count

    def batch(step: int):
        rng = np.random.default_rng([seed, step])
        frames = rng.choice(dataset.num_frames, size=batch_size, replace=dataset.num_frames < batch_size)
        return dataset.get_batch(np.sort(frames[process_index * local:(process_index + 1) * local]))

    return batch


def write_run_files(out, spec, dataset, pre, raw, changes, resume_step, dataset_info) -> None:
    """norm_stats.json, tokenizer.json, config.json of a new run; of a resumed one only what
    changed."""
    from leevla_jax.training import run_dir
    stats_path = os.path.join(out, run_dir.NORM_STATS)
    # A resumed run rewrites nothing it does not produce anew: stats and tokenizer are the
    # run's own, config.json changes only by the accepted changes (recorded).
    if not (raw is not None and os.path.isfile(stats_path)):
        dataset.stats.save(stats_path)
    tok_path = os.path.join(out, run_dir.TOKENIZER)
    if pre is not None and pre.tokenizer is not None and not os.path.isfile(tok_path):
        from leevla_jax import fileio
        with open(pre.tokenizer.file, "rb") as f:
            fileio.write_bytes(tok_path, f.read())
    if raw is None:
        run_dir.save_json_config(out, spec_to_json(spec, dataset_info))
    elif changes:
        new = dict(raw, **{k: v for k, v in spec_to_json(spec, dataset_info).items()
                           if k in ("train", "eval")})
        new["resumes"] = raw.get("resumes", []) + [{"step": resume_step, "changes": changes}]
        run_dir.save_json_config(out, new)


def _oserror_line(e: OSError) -> str:
    return f"{e.filename + ': ' if e.filename else ''}{e.strerror or e}".splitlines()[0]


def _latest_step(out: str):
    from leevla_jax.training import run_dir
    from leevla_jax.training.checkpoint import latest_complete_step
    return latest_complete_step(os.path.join(out, run_dir.CHECKPOINTS))


def main(argv=None) -> int:
    args = parse_args(argv)
    init_distributed(args)
    import jax
    from tqdm.auto import tqdm

    from leevla_jax.data import DatasetError, LiberoDataset, LoaderConfig
    from leevla_jax.training import run_dir
    from leevla_jax.training.checkpoint import Checkpointer
    from leevla_jax.training.loop import NonFiniteLossError, train
    from leevla_jax.training.sharding import make_run_mesh, mesh_size

    changes: dict = {}
    raw = None
    try:
        if args.resume:
            if args.out is None:
                raise run_dir.RunDirError("--resume needs the run folder: --resume RUN or --out RUN")
            out = args.out
            run_dir.prepare(out, resume=True)
            spec, raw, changes = resume_spec(args, out)
        else:
            spec = build_spec(args)
            out = args.out or os.path.join("runs", f"{spec.scale}-{time.strftime('%Y%m%d-%H%M%S')}")
        check_spec(spec, jax.process_count())
        try:
            mesh = make_run_mesh(args.mesh, args.fsdp)
        except ValueError as e:
            raise UsageError(str(e)) from e
        if spec.train.batch_size % mesh_size(mesh):
            raise UsageError(f"--batch-size {spec.train.batch_size}: must be a multiple of the "
                             f"{mesh_size(mesh)} devices of --mesh {args.mesh}")
        if args.mesh == "fsdp" and (spec.backbone or spec.vision or spec.lora_rank):
            raise UsageError("--mesh fsdp: not with --backbone / --vision / --lora-rank (their "
                             "step-0 checkpoint and LoRA step are data parallel only)")
        check_data_folder(spec, spec.model.image_size)
        if not args.resume:
            run_dir.prepare(out, resume=False)
    except (run_dir.RunDirError, UsageError) as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 2
    model_cfg, train_cfg = spec.model, spec.train
    pre = None
    if spec.backbone or spec.vision or spec.lora_rank:
        from leevla_jax.model.pretrained import PretrainedRun
        try:
            pre = PretrainedRun(model_cfg, train_cfg, backbone=spec.backbone,
                                lora_rank=spec.lora_rank, vision=spec.vision)
        except (OSError, ValueError) as e:  # PretrainedLoadError lists every problem
            print(f"train.py: {e}", file=sys.stderr)
            return 2
        if raw is not None and pre.model_cfg != model_cfg:
            print(f"train.py: --resume {out}: the pretrained folders no longer give the model of "
                  f"{run_dir.CONFIG}", file=sys.stderr)
            return 2
        model_cfg, train_cfg = pre.model_cfg, pre.train_cfg
        spec = dataclasses.replace(spec, model=model_cfg, train=train_cfg)  # config.json records it
        print(pre.describe(), flush=True)
    phases = {}
    t0 = time.perf_counter()
    data_dir = cached_data(spec, model_cfg.image_size) or collect_data(spec, model_cfg.image_size)
    phases["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    stats_path = os.path.join(out, run_dir.NORM_STATS)
    from leevla_jax.data import NormStats
    try:
        stats = (NormStats.load(stats_path) if args.resume and os.path.isfile(stats_path)
                 else None)
        dataset = LiberoDataset(data_dir, LoaderConfig(batch_size=train_cfg.batch_size,
                                                       chunk=model_cfg.chunk,
                                                       image_size=model_cfg.image_size,
                                                       prefetch=0), stats=stats)
    except (ValueError, OSError) as e:  # DatasetError names file / demo / key
        print(f"train.py: {e}", file=sys.stderr)
        return 2
    if pre is not None:
        pre.tokenize_dataset(dataset)  # the backbone's tokenizer.json instead of bytes
    dataset_info = {"dir": data_dir, "frames": dataset.num_frames, "max_tokens": dataset.max_tokens}
    if raw is not None and any(raw["data"].get(k) != v for k, v in dataset_info.items()
                               if k in ("frames", "max_tokens")):
        print(f"train.py: --resume {out}: the demonstrations changed since the run started "
              f"({dataset.num_frames} frames, {dataset.max_tokens} tokens now; {run_dir.CONFIG} "
              f"has {raw['data'].get('frames')}, {raw['data'].get('max_tokens')})", file=sys.stderr)
        return 2
    resume_step = None
    if args.resume:  # the checkpoint train() will restore; later metrics rows are dropped
        ckpt = Checkpointer(os.path.join(out, run_dir.CHECKPOINTS))
        resume_step = ckpt.latest_step() or 0
        ckpt.close()
    try:
        if jax.process_index() == 0:
            write_run_files(out, spec, dataset, pre, raw, changes, resume_step, dataset_info)
    except OSError as e:
        print(f"train.py: writing the run folder failed: {_oserror_line(e)}", file=sys.stderr)
        return 2
    phases["dataset_s"] = time.perf_counter() - t0
    print(f"dataset: {dataset.num_frames} frames from {len(dataset.files)} tasks ({dataset.mode})",
          flush=True)
    if args.resume:
        print(f"resuming {out} from step {resume_step}"
              + (f"; changed: {changes}" if changes else ""), flush=True)

    train_kwargs = {"resume": bool(args.resume)}
    if pre is not None:  # loaded weights -> the run's step-0 checkpoint (model/pretrained)
        train_kwargs = pre.prepare(os.path.join(out, run_dir.CHECKPOINTS), resume=bool(args.resume),
                                   num_tokens=dataset.max_tokens, mesh=mesh,
                                   report_path=os.path.join(out, "pretrained_load.json"))
    log = (run_dir.MetricsLog(out, resume_step=resume_step) if jax.process_index() == 0
           else None)
    bar = tqdm(total=train_cfg.steps, desc=f"train {spec.scale}", unit="step",
               disable=args.no_progress or jax.process_index() != 0)
    t_train = time.perf_counter()

    def on_metrics(step, metrics):
        if bar.n == 0 and step > 0:
            bar.update(step)  # resumed run
        bar.update(1)
        bar.set_postfix(loss=f"{metrics['loss']:.4f}", action=f"{metrics['action']:.4f}")
        if log is not None and (step % train_cfg.log_every == 0 or step + 1 == train_cfg.steps):
            log.log(step, metrics)

    try:
        state, metrics = train(
            model_cfg, train_cfg,
            make_batches(dataset, train_cfg.batch_size, train_cfg.seed, jax.process_index(),
                         jax.process_count()),
            checkpoint_dir=os.path.join(out, run_dir.CHECKPOINTS), **train_kwargs,
            num_tokens=dataset.max_tokens, mesh=mesh, on_metrics=on_metrics)
    except NonFiniteLossError as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 3
    except DatasetError as e:  # stream mode reads images during training
        print(f"train.py: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # read-only or full output: the last complete checkpoint is intact
        print(f"train.py: writing the run folder failed: {_oserror_line(e)}; the last complete "
              f"checkpoint is step {_latest_step(out)}", file=sys.stderr)
        return 2
    finally:
        bar.close()
        if log is not None:
            log.close()
    phases["train_s"] = time.perf_counter() - t_train
    print(f"trained {int(state.step)} steps in {phases['train_s']:.0f} s; final loss "
          f"{metrics.get('loss', float('nan')):.4f}, action L1 {metrics.get('action', float('nan')):.4f}",
          flush=True)

    if spec.eval_episodes > 0 and jax.process_index() == 0:
        t0 = time.perf_counter()
        eval_dir = os.path.join(out, "eval")
        suite = ["--suite", spec.suite] + (["--tasks", *spec.tasks] if spec.tasks else [])
        rc = run_mjx_subprocess([os.path.join(HERE, "eval.py"), "--checkpoint", out, *suite,
                                 "--episodes", str(spec.eval_episodes), "--seeds", "1",
                                 "--videos", "1", "--out", eval_dir]
                                + (["--no-progress"] if args.no_progress else []))
        if rc != 0:
            print(f"train.py: the final evaluation failed (exit code {rc}); the trained run is in "
                  f"{out}", file=sys.stderr)
            return rc
        phases["eval_s"] = time.perf_counter() - t0
    print("phases: " + ", ".join(f"{k} {v:.0f}" for k, v in phases.items()), flush=True)
    print(f"run folder: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
