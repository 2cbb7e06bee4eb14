"""Golden gradients of the differentiable loss functions (SPEC §2 stop-gradients, §8).

A forward value cannot show a missing stop-gradient; its gradient does. Each case stores the
inputs, the forward outputs and the gradient of an objective with respect to every float input:
the scalar loss itself, or Σ cotangent·output for array outputs (the cotangent is stored).
Gradients through a stop-gradient input are exactly zero (`p2p_loss` target/β, `mc_loss` target,
`dgdp_weights` θ/ω). Files live in DIR/grads/ (format in docs/parity.md).
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax import fileio, losses
from leevla_jax.reference import io

FORMAT = "leevla-golden-grads"
VERSION = 1
SUBDIR = "grads"
# Gradients sum many more terms than the forward values: float32 reassociation differences
# of a few ulps per term show up at ~1e-6 relative; 1e-4 keeps a margin and still catches
# every perturbation of tests/test_parity.py (their errors are >= 1e-2).
RTOL, ATOL = 1e-4, 1e-6


@dataclasses.dataclass(frozen=True)
class GradCase:
    name: str
    function: str
    inputs: dict  # arrays, keyed by the SPEC §2 argument names
    params: dict  # keyword hyperparameters
    wrt: tuple  # float inputs whose gradients are stored
    cotangent: np.ndarray | None = None  # for array outputs: objective = Σ cotangent·out


def _normal(seed, *shape, scale=1.0):
    return (scale * np.random.default_rng(seed).normal(size=shape)).astype(np.float32)


def build_cases() -> list[GradCase]:
    n, d = 24, 6
    a, b = _normal(101, n, d), _normal(102, n, d)
    pred = b + 0.5 * a
    rng = np.random.default_rng(103)
    assign = rng.integers(0, 5, n).astype(np.int32)
    beta = rng.uniform(0.5, 1.0, n).astype(np.float32)
    zero_a = a.copy()
    zero_a[:3] = 0.0
    theta = rng.uniform(0, 2, n).astype(np.float32)
    omega = np.exp(rng.uniform(-1, 1, n)).astype(np.float32)
    act_p, act_t = _normal(104, 8, 7), _normal(105, 8, 7)
    mask = np.array([1, 1, 1, 1, 1, 1, 0, 0], bool)
    return [
        GradCase(
            "cosine/zero_vectors", "cosine", {"a": zero_a, "b": b}, {}, ("a", "b"), _normal(106, n)
        ),
        GradCase(
            "p2p_loss/basic",
            "p2p_loss",
            {"pred": pred, "target": b, "assign": assign, "beta": beta},
            {"alpha": 1.0},
            ("pred", "target", "beta"),
        ),
        GradCase(
            "mc_loss/pred_logits",
            "mc_loss",
            {"pred": pred, "target": b},
            {"k": 5, "m": 3, "tau_c": 0.1, "logits": "pred"},
            ("pred", "target"),
        ),
        GradCase(
            "mc_loss/pred_target_logits",
            "mc_loss",
            {"pred": pred, "target": b},
            {"k": 5, "m": 3, "tau_c": 0.1, "logits": "pred_target"},
            ("pred", "target"),
        ),
        GradCase(
            "dpp_scores/basic",
            "dpp_scores",
            {"v_t": a, "v_tT": b},
            {},
            ("v_t", "v_tT"),
            _normal(107, n),
        ),
        GradCase(
            "dgdp_weights/basic",
            "dgdp_weights",
            {"theta": theta, "omega": omega},
            {},
            ("theta", "omega"),
            _normal(108, n),
        ),
        GradCase(
            "action_l1/masked",
            "action_l1",
            {"pred": act_p, "target": act_t, "mask": mask},
            {},
            ("pred", "target"),
        ),
    ]


def _call(function, inputs, params):
    fn = getattr(losses, function)
    if function == "mc_loss":
        return fn(
            inputs["pred"],
            inputs["target"],
            params["k"],
            params["m"],
            params["tau_c"],
            logits=params["logits"],
        )
    return fn(**inputs, **params)


def run_case(case: GradCase) -> dict[str, np.ndarray]:
    """-> {"loss" or "out": value, "grad.<arg>": gradient} evaluated with this package."""
    fixed = {k: v for k, v in case.inputs.items() if k not in case.wrt}

    def f(*args):
        return _call(case.function, {**fixed, **dict(zip(case.wrt, args))}, case.params)

    args = [jnp.asarray(case.inputs[k]) for k in case.wrt]
    value, vjp = jax.vjp(f, *args)
    value = np.asarray(value)
    cot = np.ones((), np.float32) if case.cotangent is None else case.cotangent
    grads = vjp(jnp.asarray(cot, jnp.float32))
    out = {"loss" if value.ndim == 0 else "out": value}
    out.update({f"grad.{k}": np.asarray(g) for k, g in zip(case.wrt, grads)})
    return out


def export(directory: str) -> dict:
    """Write DIR/grads/<function>__<case>.npz (in.*, out.*, cotangent.out) + manifest.json."""
    sub = os.path.join(directory, SUBDIR)
    os.makedirs(sub, exist_ok=True)
    entries = []
    for case in build_cases():
        outputs = run_case(case)
        arrays = {f"in.{k}": np.asarray(v) for k, v in case.inputs.items()}
        arrays.update({f"out.{k}": v for k, v in outputs.items()})
        if case.cotangent is not None:
            arrays["cotangent.out"] = case.cotangent
        file = case.name.replace("/", "__") + ".npz"
        fileio.write_atomic(os.path.join(sub, file), lambda f: np.savez(f, **arrays))
        entries.append(
            {
                "name": case.name,
                "function": case.function,
                "file": file,
                "inputs": io.describe(case.inputs),
                "params": case.params,
                "wrt": list(case.wrt),
                "outputs": io.describe(outputs),
                "rtol": RTOL,
                "atol": ATOL,
            }
        )
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "jax_version": jax.__version__,
        "cases": entries,
    }
    fileio.write_json(os.path.join(sub, "manifest.json"), manifest)
    return manifest
