"""Pretrained backbones and vision towers from Hugging Face-format directories (SPEC §3):
Qwen2 / Llama language models into the bidirectional backbone (+ `tokenizer.json`), DINOv2 /
SigLIP towers into the fused vision encoder (second-to-last layer, channel-wise concat), with a
load report and one error listing every problem. See docs/PRETRAINED.md."""

from leevla_jax.model.pretrained.assemble import (
    Checkpoints,
    convert,
    load_params,
    load_pretrained,
    mappings,
    pretrained_config,
)
from leevla_jax.model.pretrained.finetune import PretrainedRun, initial_state
from leevla_jax.model.pretrained.hf_dir import HFCheckpoint, HFDirError
from leevla_jax.model.pretrained.report import LoadReport, PretrainedLoadError
from leevla_jax.model.pretrained.tokenizer import HFTokenizer

__all__ = [
    "Checkpoints",
    "HFCheckpoint",
    "HFDirError",
    "HFTokenizer",
    "LoadReport",
    "PretrainedLoadError",
    "PretrainedRun",
    "convert",
    "initial_state",
    "load_params",
    "load_pretrained",
    "mappings",
    "pretrained_config",
]
