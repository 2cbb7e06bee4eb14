"""Train LEEVLA end to end: `python train.py --scale mini`.

On a fresh machine this one command collects the demonstrations it needs (cached under --data),
computes normalization statistics, trains with a progress bar, writes the run folder
(training/run_dir.py: config, stats, metrics, TensorBoard, orbax checkpoints) and finishes with
a short batched closed-loop evaluation whose success table it prints.

Collection and the final evaluation step MJX physics, which needs an XLA CPU flag that slows
dense training (envs/xla.py, SPEC §9): they run as subprocesses (`python -m
leevla_jax.data.collect`, `eval.py`) with the flag, and this process trains without it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Annotated, Any

import tyro

from leevla_jax.cli import UsageError, parse
from leevla_jax.config import DATA_DEFAULTS, REPLAN_DEFAULTS, SCALES, RunConfig  # noqa: F401 (DATA_DEFAULTS: API)

COLLECT_BATCH = 64
HERE = os.path.dirname(os.path.abspath(__file__))


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train LEEVLA: `python train.py --scale mini` (collect, train, evaluate). Every field of
    the run config is a flag (`--train.lr 3e-4`, short aliases `--lr`, `--steps`, ...);
    `--scale` picks the preset the flags start from. docs/TRAINING.md."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")]
    out: str | None = None  # run folder (default runs/<scale>-<time>)
    resume: bool = False  # continue the run in --out (or `--resume RUN`) with its config.json
    model_config: str | None = (
        None  # JSON ModelConfig (bare or a run's config.json) replacing the scale's model; --model.* flags then change it
    )
    progress: bool = True  # progress bar
    coordinator: str | None = None  # multi-host: coordinator HOST:PORT
    num_processes: int = 1  # multi-host: number of processes
    process_id: int = 0  # multi-host: this process's index


class PhaseError(Exception):
    """A phase cannot go on: train.py prints `train.py: <message>` and exits with `code`."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def _flag(argv: list[str], name: str) -> str | None:
    """The value of `--name V` / `--name=V` in argv (the last one, as tyro takes), else None (a
    missing value is left for tyro to report)."""
    value = None
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            value = argv[i + 1]
        elif a.startswith(name + "="):
            value = a[len(name) + 1 :]
    return value


def _prepass(argv: list[str]) -> tuple[list[str], str | None, str | None, bool]:
    """`--resume RUN` -> `--resume --out RUN`; -> (argv, --scale, --out, resume). The preset
    (or, resuming, the run's config.json) must be known before tyro parses the rest."""
    argv = list(argv)
    if "--resume" in argv:
        i = argv.index("--resume")
        if i + 1 < len(argv) and not argv[i + 1].startswith("-"):
            run = argv.pop(i + 1)
            out = _flag(argv, "--out")
            if out is not None and os.path.abspath(out) != os.path.abspath(run):
                raise UsageError(f"--resume {run} and --out {out} name different run folders")
            argv += ["--out", run]
    # SDG only modulates DPP's θ: --no-dpp turns SDG off too (as config.with_ablations does).
    if {"--no-dpp", "--train.aux.no-use-dpp"} & set(argv) and not {
        "--sdg",
        "--no-sdg",
        "--train.aux.use-sdg",
        "--train.aux.no-use-sdg",
    } & set(argv):
        argv.append("--no-sdg")
    scale = _flag(argv, "--scale")
    if scale is not None and scale not in SCALES:
        raise UsageError(f"--scale {scale!r}: no such scale; valid: {', '.join(SCALES)}")
    return argv, scale, _flag(argv, "--out"), "--resume" in argv


def _normalized(run: RunConfig) -> RunConfig:
    """Absolute paths; `--tasks a,b` / `--vision d,s` (comma-separated, as before) split."""
    split = lambda xs: tuple(x for v in xs for x in v.split(",") if x)  # noqa: E731
    data = dataclasses.replace(
        run.data,
        root=os.path.abspath(run.data.root),
        tasks=split(run.data.tasks) if run.data.tasks else None,
    )
    pre = dataclasses.replace(
        run.pretrained,
        vision=tuple(os.path.abspath(v) for v in split(run.pretrained.vision)),
        backbone=os.path.abspath(run.pretrained.backbone) if run.pretrained.backbone else None,
    )
    return dataclasses.replace(run, data=data, pretrained=pre)


def parse_args(argv=None, default: RunConfig | None = None) -> TrainArgs:
    """The command line -> TrainArgs (its `run`: `default`, or else the preset of --scale with
    the model of --model-config FILE, with the flags applied). Raises UsageError (one line:
    a type error, an unknown flag or a config's own check included)."""
    from leevla_jax.config import model_config_from_file, run_preset

    argv, scale, _, _ = _prepass(sys.argv[1:] if argv is None else argv)
    if default is None:
        default = run_preset(scale or "mini")
        path = _flag(argv, "--model-config")
        if path is not None:  # the file's model is the default the --model.* flags change
            try:
                default = dataclasses.replace(default, model=model_config_from_file(path))
            except (OSError, ValueError) as e:
                raise UsageError(f"--model-config {path}: {e}") from e
    args = parse(
        TrainArgs,
        argv,
        default=TrainArgs(run=default),
        prog="train.py",
        description=TrainArgs.__doc__,
    )
    return dataclasses.replace(args, run=_normalized(args.run))


def split_cpu(run: RunConfig) -> None:
    """`--cpu-devices` (sharding.split_cpu) before JAX starts. A process whose JAX has started
    already (an in-process caller, e.g. a test) keeps its devices, said on stderr when their
    count differs, and `auto` meshes over those."""
    import jax

    from leevla_jax.training.sharding import split_cpu as request

    if not request(run.mesh.cpu_devices):
        print(
            f"train.py: --cpu-devices {run.mesh.cpu_devices} not applied: JAX started in this "
            f"process already, with {jax.local_device_count('cpu')} CPU device(s)",
            file=sys.stderr,
        )


def init_distributed(args: TrainArgs) -> None:
    if args.num_processes > 1:
        import jax

        if args.coordinator is None:
            raise UsageError("--num-processes > 1 needs --coordinator HOST:PORT")
        if jax.devices()[0].platform == "cpu":
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(
            args.coordinator, num_processes=args.num_processes, process_id=args.process_id
        )


# Fields that may differ on --resume (accepted, recorded in config.json's "resumes"): they
# change how long the run goes on, how often it saves / logs and the final evaluation, not the
# steps already taken. Every other field must agree with config.json.
RESUMABLE = (
    "train.steps",
    "train.save_every",
    "train.keep_checkpoints",
    "train.log_every",
    "eval.episodes",
    "eval.replan_every",  # how eval.py executes the chunks; training never reads it
    "budget.minutes",  # a resumed run keeps its steps: the budget plans only new runs
    "budget.eval_reserve_min",
    "budget.eval_floor_min",
    "mesh.cpu_devices",  # like other hardware: results differ by float summation order only
)


def dotted(d: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} -> {"a.b": 1}: config fields by their dotted name (= their flag)."""
    out = {}
    for k, v in d.items():
        name = f"{prefix}.{k}" if prefix else k
        out.update(dotted(v, name) if isinstance(v, dict) else {name: v})
    return out


# (field, flag, test, allowed range): checked before anything is collected, compiled or written.
CHECKS = (
    ("train.steps", "--steps", lambda v: v >= 1, ">= 1"),
    ("train.batch_size", "--batch-size", lambda v: v >= 1, ">= 1"),
    ("train.save_every", "--save-every", lambda v: v >= 1, ">= 1"),
    ("train.keep_checkpoints", "--train.keep-checkpoints", lambda v: v >= 1, ">= 1"),
    ("train.log_every", "--train.log-every", lambda v: v >= 1, ">= 1"),
    ("train.lr", "--lr", lambda v: v > 0, "> 0"),
    ("train.warmup_steps", "--train.warmup-steps", lambda v: v >= 0, ">= 0"),
    ("train.shift_pixels", "--train.shift-pixels", lambda v: 0 <= v <= 16, "in [0, 16] (0 = off)"),
    ("train.policy_ema", "--train.policy-ema", lambda v: 0 <= v < 1, "in [0, 1) (0 = off)"),
    ("train.aux_batch", "--train.aux-batch", lambda v: v >= 0, ">= 0 (0 = the whole batch)"),
    ("data.demos_per_task", "--demos", lambda v: v >= 1, ">= 1"),
    ("data.dart_noise", "--dart-noise", lambda v: v >= 0, ">= 0 (0 = off)"),
    ("eval.episodes", "--eval-episodes", lambda v: v >= 0, ">= 0 (0 skips the evaluation)"),
    (
        "eval.replan_every",
        "--eval-replan-every",
        lambda v: v is None or v >= 1,
        ">= 1 (a query every K steps; unset: the whole chunk)",
    ),
    ("budget.minutes", "--budget-min", lambda v: v >= 0, ">= 0 (0 = off)"),
    ("budget.eval_reserve_min", "--budget.eval-reserve-min", lambda v: v >= 0, ">= 0"),
    ("budget.eval_floor_min", "--budget.eval-floor-min", lambda v: v >= 0, ">= 0"),
    ("pretrained.lora_rank", "--lora-rank", lambda v: v >= 0, ">= 0 (0 = off)"),
    ("mesh.cpu_devices", "--cpu-devices", lambda v: v >= 1, ">= 1"),
)


def check_run(run: RunConfig, process_count: int = 1) -> None:
    """Raises UsageError naming the first flag outside its range, or an unknown suite / task."""
    import envs

    # asdict, not config_to_dict: fields left out of the JSON at their default are checked too.
    values = dotted(dataclasses.asdict(dataclasses.replace(run, model=None)))
    for field, flag, ok, allowed in CHECKS:
        if not ok(values[field]):
            raise UsageError(f"{flag} {values[field]}: must be {allowed}")
    suite, tasks = run.data.suite, run.data.tasks
    if suite != "all" and suite not in envs.SUITES:
        raise UsageError(
            f"--suite {suite!r}: no such suite; valid: {', '.join(envs.SUITES)} or 'all'"
        )
    known = [t for s in (envs.SUITES if suite == "all" else [suite]) for t in envs.SUITES[s]]
    unknown = [t for t in tasks or () if t not in known]
    if unknown:
        raise UsageError(
            f"--tasks: {', '.join(unknown)} not in suite {suite!r}; valid: {', '.join(known)}"
        )
    if run.budget.minutes > 0 and process_count > 1:
        raise UsageError(
            f"--budget-min {run.budget.minutes:g}: a single-process run only (each process "
            "would time its own steps); pass --steps N"
        )
    if run.budget.minutes > 0 and run.train.warmup_steps < 2:
        raise UsageError(
            f"--budget-min {run.budget.minutes:g}: needs --train.warmup-steps >= 2 (the steps it "
            f"times), got {run.train.warmup_steps}; or pass --steps N"
        )
    if run.train.batch_size % process_count:
        raise UsageError(
            f"--batch-size {run.train.batch_size}: must be a multiple of the "
            f"{process_count} processes"
        )
    if run.eval.replan_every is not None and run.eval.replan_every > run.model.chunk:
        preset = REPLAN_DEFAULTS.get(run.scale)
        raise UsageError(
            f"--eval-replan-every {run.eval.replan_every}: must be at most the chunk, "
            f"{run.model.chunk} (--model.chunk, the actions the policy predicts per query"
            + (f"; the {run.scale} preset's is {preset}" if preset else "")
            + ")"
        )
    if run.train.aux_batch > run.train.batch_size:
        raise UsageError(
            f"--train.aux-batch {run.train.aux_batch}: must be at most --batch-size "
            f"{run.train.batch_size}"
        )


def check_data_folder(run: RunConfig, image_size: int) -> None:
    """Before collection: every .hdf5 in the suite folder(s) that is not one of the suite's task
    files (those collection validates and recollects) must be a readable dataset, or the loader
    would fail on it after collection. Metadata only: cheap."""
    if run.data.tasks:
        return  # the loader reads only the task files
    import envs
    from leevla_jax.data.libero_hdf5 import DatasetError, inspect_task_file

    for suite in envs.SUITES if run.data.suite == "all" else [run.data.suite]:
        folder = os.path.join(run.data.folder(image_size), suite)
        if not os.path.isdir(folder):
            continue
        expected = {f"{t}_demo.hdf5" for t in envs.SUITES[suite]}
        for name in sorted(os.listdir(folder)):
            if name.endswith(".hdf5") and not name.startswith(".") and name not in expected:
                try:
                    inspect_task_file(os.path.join(folder, name))
                except DatasetError as e:
                    raise UsageError(
                        f"{e} (not a task file of suite {suite!r}: move it out of {folder})"
                    ) from e


def build_run(argv=None) -> tuple[TrainArgs, RunConfig]:
    """A new run: the preset of --scale (its model replaced by --model-config FILE's), the
    flags applied. Steps named on the command line turn the preset's time budget off."""
    args = parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if args.run.budget.minutes > 0 and (
        _flag(argv, "--steps") is not None or _flag(argv, "--train.steps") is not None
    ):
        off = dataclasses.replace(args.run.budget, minutes=0.0)
        args = dataclasses.replace(args, run=dataclasses.replace(args.run, budget=off))
    return args, args.run


def build_configs(argv=None):
    """(ModelConfig, TrainConfig) of a new run from the command line (bench / tools use this)."""
    _, run = build_run(argv)
    return run.model, run.train


def resume_run(argv, out: str) -> tuple[TrainArgs, RunConfig, dict, dict]:
    """The config of the run in OUT (its config.json) with the accepted changes of the flags.
    -> (args, run, raw config.json, {field: [old, new]}). A flag that contradicts config.json
    raises run_dir.RunDirError naming the field."""
    from leevla_jax.config import model_config_from_file, run_config_from_json
    from leevla_jax.training import run_dir

    raw = run_dir.load_raw_config(out)
    try:
        recorded = run_config_from_json(raw)
    except (KeyError, TypeError, IndexError, ValueError) as e:
        raise run_dir.RunDirError(f"{out}/{run_dir.CONFIG}: cannot resume from it ({e})") from e
    args = parse_args(argv, default=recorded)
    if "pretrained" not in raw:  # written before the pretrained sources were recorded
        recorded = dataclasses.replace(recorded, pretrained=args.run.pretrained)
    if "mesh" not in raw:  # written before the mesh was recorded: the flags' mesh
        recorded = dataclasses.replace(recorded, mesh=args.run.mesh)
    new, old = (dotted(dataclasses.asdict(r)) for r in (args.run, recorded))  # every field
    if args.model_config:
        try:
            model = model_config_from_file(args.model_config)
        except (OSError, ValueError) as e:
            raise run_dir.RunDirError(f"--model-config {args.model_config}: {e}") from e
        if model != recorded.model:
            raise run_dir.RunDirError(
                f"--resume {out}: --model-config {args.model_config} "
                f"contradicts the model recorded in {run_dir.CONFIG}"
            )
    changes = {}
    for field, value in new.items():
        if value == old.get(field):
            continue
        if field not in RESUMABLE:
            raise run_dir.RunDirError(
                f"--resume {out}: --{field} {value!r} contradicts {field} = {old.get(field)!r} "
                f"in {run_dir.CONFIG}; drop the flag (the run keeps its config) or start a new "
                f"--out. May change on resume: {', '.join(RESUMABLE)}"
            )
        changes[field] = [old.get(field), value]
    return args, dataclasses.replace(args.run, pretrained=recorded.pretrained), raw, changes


def run_mjx_subprocess(cmd: list[str]) -> int:
    """Run a physics phase (collection, evaluation) in its own process, with the MJX flag."""
    from envs.xla import with_mjx_flag

    return subprocess.run(
        [sys.executable, *cmd], env=with_mjx_flag(os.environ), cwd=HERE
    ).returncode


def cached_data(run: RunConfig, image_size: int):
    """The task files if every one of them is already complete in the cache (the check
    `python -m leevla_jax.data.collect` makes before skipping a task), else None. Saves starting
    the collection process (MJX import and model build) when nothing is to be collected."""
    import envs
    from envs import tasks as env_tasks
    from leevla_jax.data.collection import incomplete_reason, task_file_name

    folder = run.data.folder(image_size)
    suites = list(envs.SUITES) if run.data.suite == "all" else [run.data.suite]
    chosen = [  # (suite, task) pairs
        (s, t)
        for s in suites
        for t in envs.SUITES[s]
        if run.data.tasks is None or t in run.data.tasks
    ]
    paths = [os.path.join(folder, s, task_file_name(t)) for s, t in chosen]
    for path, (_, task) in zip(paths, chosen):
        instruction = env_tasks.TASKS[task].instruction
        reason = incomplete_reason(
            path, run.data.demos_per_task, image_size, instruction, run.data.dart_noise
        )
        if reason is not None:
            return None
    print(f"data: all {len(paths)} task files complete in {folder}", flush=True)
    if run.data.tasks:
        return paths
    return os.path.join(folder, run.data.suite) if run.data.suite != "all" else folder


def collect_data(run: RunConfig, image_size: int, progress: bool = True):
    """`python -m leevla_jax.data.collect` into `run.data.folder`/<suite>/ (complete task files are
    reused; its progress bars only with `progress`); -> the suite folder, or the task files with
    --tasks."""
    folder = run.data.folder(image_size)
    tasks, demos = run.data.tasks, run.data.demos_per_task
    with tempfile.TemporaryDirectory() as tmp:
        summary_path = os.path.join(tmp, "summary.json")
        # 64 envs per vmapped call: a 128-env collection hung here in JAX's batched LAPACK
        # kernels (the SPEC §9 deadlock), 64 has not.
        cmd = [
            "-m",
            "leevla_jax.data.collect",
            "--suite",
            run.data.suite,
            "--episodes",
            str(demos),
            "--out",
            folder,
            "--seed",
            "0",
            "--image-size",
            str(image_size),
            "--batch",
            str(COLLECT_BATCH),
            "--dart-noise",
            repr(run.data.dart_noise),
            "--summary-json",
            summary_path,
        ]
        cmd += (["--tasks", *tasks] if tasks else []) + ([] if progress else ["--no-progress"])
        rc = run_mjx_subprocess(cmd)
        if not os.path.isfile(summary_path):
            raise PhaseError(f"collection failed (exit code {rc}); see its output above", 1)
        with open(summary_path) as f:
            summary = json.load(f)
    if summary["incomplete"]:
        raise PhaseError(
            f"collection fell short of {demos} successful demos for "
            f"{summary['incomplete']}; not training on a partial suite",
            1,
        )
    if tasks:
        return [t["path"] for t in summary["tasks"]]
    return os.path.join(folder, run.data.suite) if run.data.suite != "all" else folder


def make_batches(dataset, batch_size: int, seed: int, process_index: int, process_count: int):
    """step -> batch: a seeded draw of frames per step, so a resumed run sees the same batches.
    Each process takes its slice of the global batch (multi-host data parallelism)."""
    import numpy as np

    local = batch_size // process_count

    def batch(step: int):
        rng = np.random.default_rng([seed, step])
        frames = rng.choice(
            dataset.num_frames, size=batch_size, replace=dataset.num_frames < batch_size
        )
        return dataset.get_batch(
            np.sort(frames[process_index * local : (process_index + 1) * local])
        )

    return batch


def write_run_files(out, run, dataset, pre, raw, changes, resume_step, dataset_info) -> None:
    """norm_stats.json, tokenizer.json, config.json of a new run; of a resumed one only what
    changed."""
    from leevla_jax.config import run_config_to_json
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
        run_dir.save_json_config(out, run_config_to_json(run, dataset_info))
    elif changes:
        new = dict(
            raw,
            **{
                k: v
                for k, v in run_config_to_json(run, dataset_info).items()
                if k in ("train", "eval")
            },
        )
        new["resumes"] = raw.get("resumes", []) + [{"step": resume_step, "changes": changes}]
        run_dir.save_json_config(out, new)


def _oserror_line(e: OSError) -> str:
    return f"{e.filename + ': ' if e.filename else ''}{e.strerror or e}".splitlines()[0]


def _latest_step(out: str):
    from leevla_jax.training import run_dir
    from leevla_jax.training.checkpoint import latest_complete_step

    return latest_complete_step(os.path.join(out, run_dir.CHECKPOINTS))


@dataclasses.dataclass(frozen=True)
class Setup:
    """What the phases share: the parsed flags, the run config, its folder and mesh; for a
    resumed run its recorded config.json (`raw`) and the accepted flag changes; the loaded
    pretrained weights (`pre`, model/pretrained) or None."""

    args: TrainArgs
    run: RunConfig
    out: str
    resume: bool
    raw: dict | None
    changes: dict
    mesh: Any
    pre: Any = None


@contextlib.contextmanager
def _timed(phases: dict, name: str):
    t0 = time.perf_counter()
    yield
    phases[name] = time.perf_counter() - t0


def setup_run(argv: list[str]) -> Setup:
    """Parse the flags (or the resumed run's config.json), check them against the devices and the
    data folder, and prepare the run folder."""
    from leevla_jax.training import run_dir

    changes: dict = {}
    raw = None
    try:
        _, _, out, resume = _prepass(argv)
        if resume:
            if out is None:
                raise run_dir.RunDirError(
                    "--resume needs the run folder: --resume RUN or --out RUN"
                )
            run_dir.prepare(out, resume=True)
            args, run, raw, changes = resume_run(argv, out)
        else:
            args, run = build_run(argv)
            out = args.out or os.path.join("runs", f"{run.scale}-{time.strftime('%Y%m%d-%H%M%S')}")
        split_cpu(run)
        init_distributed(args)
        import jax

        from leevla_jax.training.sharding import make_run_mesh, mesh_size

        check_run(run, jax.process_count())
        try:
            mesh = make_run_mesh(run.mesh.kind, run.mesh.fsdp)
        except ValueError as e:
            raise UsageError(str(e)) from e
        if run.train.batch_size % mesh_size(mesh):
            raise UsageError(
                f"--batch-size {run.train.batch_size}: must be a multiple of the "
                f"{mesh_size(mesh)} devices of --mesh {run.mesh.kind}"
            )
        if run.mesh.kind == "fsdp" and run.pretrained.used:
            raise UsageError(
                "--mesh fsdp: not with --backbone / --vision / --lora-rank (their "
                "step-0 checkpoint and LoRA step are data parallel only)"
            )
        check_data_folder(run, run.model.image_size)
        if not resume:
            run_dir.prepare(out, resume=False)
    except (run_dir.RunDirError, UsageError) as e:
        raise PhaseError(str(e)) from e
    return Setup(args, run, out, resume, raw, changes, mesh)


def load_pretrained(s: Setup) -> Setup:
    """With --backbone / --vision / --lora-rank: load the weights; the run's model and train
    config become the loaded ones (what config.json records)."""
    if not s.run.pretrained.used:
        return s
    from leevla_jax.model.pretrained import PretrainedRun
    from leevla_jax.training import run_dir

    try:
        pre = PretrainedRun(
            s.run.model,
            s.run.train,
            backbone=s.run.pretrained.backbone,
            lora_rank=s.run.pretrained.lora_rank,
            vision=s.run.pretrained.vision,
        )
    except (OSError, ValueError) as e:  # PretrainedLoadError lists every problem
        raise PhaseError(str(e)) from e
    if s.raw is not None and pre.model_cfg != s.run.model:
        raise PhaseError(
            f"--resume {s.out}: the pretrained folders no longer give the model of {run_dir.CONFIG}"
        )
    print(pre.describe(), flush=True)
    run = dataclasses.replace(s.run, model=pre.model_cfg, train=pre.train_cfg)
    return dataclasses.replace(s, run=run, pre=pre)


def load_dataset(s: Setup, data_dir):
    """The demonstrations with their normalization statistics (a resumed run keeps its own), and
    the run folder's files. -> (dataset, resume_step: the checkpoint training restores, or None)."""
    import jax

    from leevla_jax.data import LiberoDataset, LoaderConfig, NormStats
    from leevla_jax.training import run_dir
    from leevla_jax.training.checkpoint import Checkpointer

    model_cfg, out = s.run.model, s.out
    stats_path = os.path.join(out, run_dir.NORM_STATS)
    try:
        stats = NormStats.load(stats_path) if s.resume and os.path.isfile(stats_path) else None
        dataset = LiberoDataset(
            data_dir,
            LoaderConfig(
                chunk=model_cfg.chunk,
                image_size=model_cfg.image_size,
            ),
            stats=stats,
        )
    except (ValueError, OSError) as e:  # DatasetError names file / demo / key
        raise PhaseError(str(e)) from e
    if s.pre is not None:
        s.pre.tokenize_dataset(dataset)  # the backbone's tokenizer.json instead of bytes
    info = {"dir": data_dir, "frames": dataset.num_frames, "max_tokens": dataset.max_tokens}
    if s.raw is not None and any(
        s.raw["data"].get(k) != v for k, v in info.items() if k in ("frames", "max_tokens")
    ):
        raise PhaseError(
            f"--resume {out}: the demonstrations changed since the run started "
            f"({dataset.num_frames} frames, {dataset.max_tokens} tokens now; {run_dir.CONFIG} "
            f"has {s.raw['data'].get('frames')}, {s.raw['data'].get('max_tokens')})"
        )
    resume_step = None
    if s.resume:  # the checkpoint train() will restore; later metrics rows are dropped
        ckpt = Checkpointer(os.path.join(out, run_dir.CHECKPOINTS))
        resume_step = ckpt.latest_step() or 0
        ckpt.close()
    try:
        if jax.process_index() == 0:
            write_run_files(out, s.run, dataset, s.pre, s.raw, s.changes, resume_step, info)
    except OSError as e:
        raise PhaseError(f"writing the run folder failed: {_oserror_line(e)}") from e
    print(
        f"dataset: {dataset.num_frames} frames from {len(dataset.files)} tasks ({dataset.mode})",
        flush=True,
    )
    if s.resume:
        print(
            f"resuming {out} from step {resume_step}"
            + (f"; changed: {s.changes}" if s.changes else ""),
            flush=True,
        )
    return dataset, resume_step


def train_phase(s: Setup, dataset, resume_step, started: float):
    """The training loop (training/loop.py) with the progress bar and the metrics log; under a
    time budget (a new run's `--budget-min`) first the probe, then the planned steps
    (training/budget.py). started: time.perf_counter() when train.py began.
    -> (final TrainState, last step's metrics)."""
    import jax
    from tqdm.auto import tqdm

    from leevla_jax.data import DatasetError
    from leevla_jax.training import run_dir
    from leevla_jax.training.budget import recent_step_s
    from leevla_jax.training.loop import NonFiniteLossError, train
    from leevla_jax.training.preemption import stop_on_signals
    from leevla_jax.training.sharding import mesh_size

    model_cfg, train_cfg, out = s.run.model, s.run.train, s.out
    budgeted = s.run.budget.minutes > 0 and not s.resume
    checkpoints = os.path.join(out, run_dir.CHECKPOINTS)
    train_kwargs = {"resume": s.resume}
    if s.pre is not None:  # loaded weights -> the run's step-0 checkpoint (model/pretrained)
        train_kwargs = s.pre.prepare(
            checkpoints,
            resume=s.resume,
            num_tokens=dataset.max_tokens,
            report_path=os.path.join(out, "pretrained_load.json"),
        )
    log = run_dir.MetricsLog(out, resume_step=resume_step) if jax.process_index() == 0 else None
    if jax.process_index() == 0:
        print(
            f"training on {mesh_size(s.mesh)} {jax.devices()[0].platform} device(s), "
            f"--mesh {s.run.mesh.kind}",
            flush=True,
        )
    bar = tqdm(
        total=train_cfg.steps,
        desc=f"train {s.run.scale}",
        unit="step",
        disable=not s.args.progress or jax.process_index() != 0,
    )

    step_ends: list[float] = []  # wall clock after each step (the budget's probe times)

    def on_metrics(step, metrics):
        step_ends.append(time.perf_counter())
        if bar.n == 0 and step > 0:
            bar.update(step)  # resumed run
        bar.update(1)
        bar.set_postfix(loss=f"{metrics['loss']:.4f}", action=f"{metrics['action']:.4f}")
        if log is not None and (step % train_cfg.log_every == 0 or step + 1 == train_cfg.steps):
            log.log(step, metrics)

    batches = make_batches(
        dataset, train_cfg.batch_size, train_cfg.seed, jax.process_index(), jax.process_count()
    )

    def run_to(steps: int, should_stop=None, **kwargs):
        state, metrics = train(
            model_cfg,
            train_cfg,
            batches,
            checkpoint_dir=checkpoints,
            **{**train_kwargs, **kwargs},
            num_steps=steps,
            num_tokens=dataset.max_tokens,
            mesh=s.mesh,
            on_metrics=on_metrics,
            should_stop=lambda n: stop(n) or (should_stop is not None and should_stop(n)),
        )
        if stop():  # the loop saved the state at the step it stopped at
            raise PhaseError(
                f"stopped by {stop.name} after step {int(state.step)} of {train_cfg.steps}, "
                f"checkpoint saved; continue with `python train.py --resume {out}`",
                code=128 + stop.signum,
            )
        return state, metrics

    try:
        with stop_on_signals(enabled=jax.process_count() == 1) as stop:
            if not budgeted:
                return run_to(train_cfg.steps)
            probe_start = time.perf_counter()
            run_to(train_cfg.warmup_steps)
            train_cfg, plan = plan_budget(s, started, [probe_start, *step_ends])
            bar.total = train_cfg.steps
            bar.refresh()
            state, metrics = run_to(  # from the probe's checkpoint
                train_cfg.steps,
                resume=True,
                should_stop=lambda _: plan.stops(
                    time.perf_counter() - started, recent_step_s(step_ends)
                ),
            )
            if int(state.step) < train_cfg.steps:
                record_budget_stop(
                    s, int(state.step), train_cfg.steps, time.perf_counter() - started
                )
            return state, metrics
    except NonFiniteLossError as e:
        raise PhaseError(str(e), code=3) from e
    except DatasetError as e:  # stream mode reads images during training
        raise PhaseError(str(e)) from e
    except OSError as e:  # read-only or full output: the last complete checkpoint is intact
        raise PhaseError(
            f"writing the run folder failed: {_oserror_line(e)}; the last complete "
            f"checkpoint is step {_latest_step(out)}"
        ) from e
    finally:
        bar.close()
        if log is not None:
            log.close()


def plan_budget(s: Setup, started: float, probe_clock: list[float]):
    """The budget's step count from the probe (training/budget.py), recorded in config.json
    (train.steps and "budget_plan"). probe_clock: the wall clock before the probe's first step
    and after each of its steps. -> (the run's TrainConfig with the planned steps, the
    BudgetPlan, whose deadline_s stops the continuation)."""
    import jax

    from leevla_jax.training import run_dir
    from leevla_jax.training.budget import BudgetError, plan_steps

    budget = s.run.budget
    evaluates = s.run.eval.episodes > 0
    try:
        plan = plan_steps(
            60 * budget.minutes,
            probe_clock[-1] - started,
            60 * budget.eval_reserve_min if evaluates else 0.0,
            [b - a for a, b in zip(probe_clock, probe_clock[1:])],
            60 * min(budget.eval_floor_min, budget.eval_reserve_min) if evaluates else 0.0,
        )
    except BudgetError as e:
        raise PhaseError(
            f"--budget-min {budget.minutes:g}: {e}; the run folder {s.out} holds the probe's "
            "checkpoint: `--resume RUN --steps N` continues it"
        ) from e
    if jax.process_index() == 0:
        raw = run_dir.load_raw_config(s.out)
        raw["train"]["steps"] = plan.steps
        raw["budget_plan"] = plan.to_json()
        run_dir.save_json_config(s.out, raw)
    print(
        f"budget {budget.minutes:g} min: {plan.steps} steps ({plan.step_s:.3f} s a step, "
        f"{plan.elapsed_s / 60:.1f} min gone, {plan.eval_reserve_s / 60:.1f} min kept for the "
        f"final evaluation; training stops at {plan.deadline_s / 60:.1f} min at the latest)",
        flush=True,
    )
    return dataclasses.replace(s.run.train, steps=plan.steps), plan


def record_budget_stop(s: Setup, step: int, steps: int, elapsed_s: float) -> None:
    """The budget's deadline ended training at `step` of the planned `steps`, `elapsed_s` after
    train.py started: config.json's "budget_plan" records both (train.steps stays the plan,
    which `--resume` finishes)."""
    import jax

    from leevla_jax.training import run_dir

    if jax.process_index() == 0:
        raw = run_dir.load_raw_config(s.out)
        raw["budget_plan"]["stopped_at_step"] = step
        raw["budget_plan"]["stopped_at_s"] = round(elapsed_s, 1)
        run_dir.save_json_config(s.out, raw)
    print(
        f"budget {s.run.budget.minutes:g} min: the steps ran slower than the probe's; training "
        f"stopped at its deadline, {elapsed_s / 60:.1f} min in, after {step} of {steps} steps "
        f"(`train.py --resume {s.out}` finishes the schedule)",
        flush=True,
    )


def evaluate_phase(s: Setup) -> None:
    """The short closed-loop evaluation of the trained run: eval.py in its own process (the MJX
    flag), one seed, one video per task, into RUN/eval."""
    run = s.run
    suite = ["--suite", run.data.suite] + (["--tasks", *run.data.tasks] if run.data.tasks else [])
    rc = run_mjx_subprocess(
        [
            os.path.join(HERE, "eval.py"),
            "--checkpoint",
            s.out,
            *suite,
            "--episodes",
            str(run.eval.episodes),
            "--seeds",
            "1",
            "--videos",
            "1",
            "--out",
            os.path.join(s.out, "eval"),
        ]
        + (["--no-progress"] if not s.args.progress else [])
    )
    if rc != 0:
        raise PhaseError(
            f"the final evaluation failed (exit code {rc}); the trained run is in {s.out}", rc
        )


def main(argv=None) -> int:
    """collect -> dataset -> train -> evaluate; 0 on success, 2 for bad input or an unwritable
    run folder, 3 for a non-finite loss, 128 + N after signal N (SIGTERM, SIGINT: the state is
    checkpointed at the step it stopped at, training/preemption.py), the evaluation's exit code
    if it fails."""
    started = time.perf_counter()
    argv = list(sys.argv[1:] if argv is None else argv)
    phases: dict[str, float] = {}
    try:
        s = load_pretrained(setup_run(argv))
        size = s.run.model.image_size
        with _timed(phases, "collect_s"):
            data_dir = cached_data(s.run, size) or collect_data(s.run, size, s.args.progress)
        with _timed(phases, "dataset_s"):
            dataset, resume_step = load_dataset(s, data_dir)
        with _timed(phases, "train_s"):
            state, metrics = train_phase(s, dataset, resume_step, started)
        print(
            f"trained {int(state.step)} steps in {phases['train_s']:.0f} s; final loss "
            f"{metrics.get('loss', float('nan')):.4f}, action L1 "
            f"{metrics.get('action', float('nan')):.4f}",
            flush=True,
        )
        import jax

        if s.run.eval.episodes > 0 and jax.process_index() == 0:
            with _timed(phases, "eval_s"):
                evaluate_phase(s)
    except PhaseError as e:
        print(f"train.py: {e}", file=sys.stderr)
        return e.code
    print("phases: " + ", ".join(f"{k} {v:.0f}" for k, v in phases.items()), flush=True)
    print(f"run folder: {s.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
