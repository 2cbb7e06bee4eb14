"""Golden vectors of the public loss functions (SPEC §8): fixed inputs, hyperparameters, outputs.

Each case is a (function, inputs, params) triple. `run_case` evaluates it with this package;
`export` writes one `.npz` per case plus `manifest.json` (format in docs/golden_format.md).
Inputs are made with NumPy's seeded generator, so they do not depend on JAX's PRNG; k-means
stores the seeding uniforms so that another implementation can reproduce it without JAX.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax import losses
from leevla_jax import fileio

FORMAT = "leevla-golden"
VERSION = 1
# float32 tolerances a faithful float32 implementation meets (SPEC §8: losses ≤ 1e-5).
RTOL, ATOL = 1e-5, 1e-5


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    function: str
    inputs: dict
    params: dict


def _normal(seed, *shape):
    return np.random.default_rng(seed).normal(size=shape).astype(np.float32)


def _kmeans_inputs(x, num_clusters, seed):
    key = jax.random.PRNGKey(seed)
    return {
        "x": x,
        "key": np.asarray(jax.random.key_data(key)),
        "uniforms": np.asarray(losses.kmeans_seeding_uniforms(key, num_clusters)),
    }


def _np_cos_matrix(a, b):
    """Inputs are built with NumPy so they do not move when the code under test changes."""
    na = np.maximum(np.linalg.norm(a, axis=-1), 1e-8)
    nb = np.maximum(np.linalg.norm(b, axis=-1), 1e-8)
    return ((a @ b.T) / na[:, None] / nb[None, :]).astype(np.float32)


def build_cases() -> list[Case]:
    """All golden cases, including the SPEC §2 edge cases."""
    n, d, dm, m = 32, 8, 6, 7
    cases = []
    a, b = _normal(1, n, d), _normal(2, n, d)
    zero_a = a.copy()
    zero_a[:3] = 0.0
    cases += [
        Case("cosine/basic", "cosine", {"a": a, "b": b}, {}),
        Case("cosine/zero_vectors", "cosine", {"a": zero_a, "b": b}, {}),
    ]

    blobs = np.concatenate(
        [c + 0.2 * _normal(3 + i, 8, d) for i, c in enumerate(_normal(9, 4, d) * 4)]
    )
    dup = np.repeat(_normal(10, 3, d), 4, axis=0)
    cases += [
        Case("kmeans/basic", "kmeans", _kmeans_inputs(a, 5, 0), {"num_clusters": 5, "iters": 10}),
        Case(
            "kmeans/blobs", "kmeans", _kmeans_inputs(blobs, 4, 1), {"num_clusters": 4, "iters": 10}
        ),
        Case(
            "kmeans/duplicates_fewer_distinct_than_clusters",
            "kmeans",
            _kmeans_inputs(dup, 5, 2),
            {"num_clusters": 5, "iters": 10},
        ),
        Case(
            "kmeans/zero_features",
            "kmeans",
            _kmeans_inputs(np.zeros((6, d), np.float32), 3, 3),
            {"num_clusters": 3, "iters": 3},
        ),
    ]
    assign, centroids = map(np.asarray, losses.kmeans(blobs, 4, jax.random.PRNGKey(1)))
    tie_x = blobs.copy()
    tie_x[5] = tie_x[1]
    tie_assign, tie_centroids = map(np.asarray, losses.kmeans(tie_x, 4, jax.random.PRNGKey(1)))
    cases += [
        Case(
            "p2p_order/basic",
            "p2p_order",
            {"x": blobs, "assign": assign, "centroids": centroids},
            {},
        ),
        Case(
            "p2p_order/duplicate_ties",
            "p2p_order",
            {"x": tie_x, "assign": tie_assign, "centroids": tie_centroids},
            {},
        ),
    ]
    rng = np.random.default_rng(11)
    p_assign = rng.integers(0, 6, n).astype(np.int32)
    p_assign[p_assign == 2] = 3  # an empty cluster
    beta = rng.uniform(0.5, 1.0, n).astype(np.float32)
    cases += [
        Case(
            "p2p_loss/basic",
            "p2p_loss",
            {"pred": a, "target": b, "assign": p_assign, "beta": beta},
            {"alpha": 1.0},
        ),
        Case(
            "p2p_loss/no_alpha",
            "p2p_loss",
            {"pred": a, "target": b, "assign": p_assign, "beta": beta},
            {"alpha": 0.0},
        ),
        Case(
            "p2p_loss/zero_pred",
            "p2p_loss",
            {"pred": np.zeros_like(a), "target": b, "assign": p_assign, "beta": beta},
            {"alpha": 1.0},
        ),
    ]
    sim = _np_cos_matrix(b, b)
    small = _normal(12, 5, d)
    cases += [
        Case("mutual_neighbors/basic", "mutual_neighbors", {"sim": sim}, {"k": 10, "m": 5}),
        Case(
            "mutual_neighbors/all_ties",
            "mutual_neighbors",
            {"sim": np.ones((8, 8), np.float32)},
            {"k": 3, "m": 2},
        ),
        Case(
            "mutual_neighbors/n_le_k",
            "mutual_neighbors",
            {"sim": _np_cos_matrix(small, small)},
            {"k": 10, "m": 5},
        ),
    ]
    pred = b + 0.5 * a
    odd = np.array([[1, 0], [1, 0.01], [0, 1], [-1, -1]], np.float32)
    cases += [
        Case(
            "mc_loss/basic",
            "mc_loss",
            {"pred": pred, "target": b},
            {"k": 10, "m": 5, "tau_c": 0.1, "logits": "pred"},
        ),
        Case(
            "mc_loss/pred_target_logits",
            "mc_loss",
            {"pred": pred, "target": b},
            {"k": 10, "m": 5, "tau_c": 0.1, "logits": "pred_target"},
        ),
        Case(
            "mc_loss/n_le_k",
            "mc_loss",
            {"pred": small + 0.1, "target": small},
            {"k": 10, "m": 5, "tau_c": 0.1, "logits": "pred"},
        ),
        Case(
            "mc_loss/zero_target",
            "mc_loss",
            {"pred": small, "target": np.zeros_like(small)},
            {"k": 10, "m": 5, "tau_c": 0.1, "logits": "pred"},
        ),
        Case(
            "mc_loss/some_anchors_without_positives",
            "mc_loss",
            {"pred": _normal(13, 4, 2), "target": odd},
            {"k": 1, "m": 0, "tau_c": 0.1, "logits": "pred"},
        ),
    ]
    x_t, c = _normal(14, n, dm), _normal(16, m, dm)
    c_mask = np.array([1, 1, 1, 0, 1, 0, 0], bool)
    r_t = np.tanh(_normal(19, n))
    r_tT = np.tanh(_normal(20, n))
    theta = np.random.default_rng(21).uniform(0, 2, n).astype(np.float32)
    omega = np.exp(np.random.default_rng(22).uniform(-1, 1, n)).astype(np.float32)
    cases += [
        Case("dpp_scores/basic", "dpp_scores", {"v_t": a, "v_tT": b}, {}),
        Case("dpp_scores/zero_vectors", "dpp_scores", {"v_t": zero_a, "v_tT": b}, {}),
        Case(
            "instruction_relevance/basic",
            "instruction_relevance",
            {"x": x_t, "c": c, "c_mask": c_mask},
            {},
        ),
        Case(
            "instruction_relevance/fully_masked",
            "instruction_relevance",
            {"x": x_t, "c": c, "c_mask": np.zeros(m, bool)},
            {},
        ),
        Case(
            "sdg_factor/basic",
            "sdg_factor",
            {"r_t": r_t, "r_tT": r_tT},
            {"tau": 1.0, "delta": 0.25, "tau_gain": None},
        ),
        Case(
            "sdg_factor/temperatures",
            "sdg_factor",
            {"r_t": r_t, "r_tT": r_tT},
            {"tau": 0.5, "delta": 0.1, "tau_gain": 2.0},
        ),
        Case(
            "sdg_factor/all_equal_drift",
            "sdg_factor",
            {"r_t": np.full(n, 0.2, np.float32), "r_tT": np.full(n, 0.6, np.float32)},
            {"tau": 1.0, "delta": 0.25, "tau_gain": None},
        ),
        Case("dgdp_weights/basic", "dgdp_weights", {"theta": theta, "omega": omega}, {}),
    ]
    act_p, act_t = _normal(17, 8, 7), _normal(18, 8, 7)
    cases += [
        Case("action_l1/basic", "action_l1", {"pred": act_p, "target": act_t}, {}),
        Case(
            "action_l1/masked",
            "action_l1",
            {"pred": act_p, "target": act_t, "mask": np.array([1, 1, 1, 1, 1, 0, 0, 0], bool)},
            {},
        ),
        Case(
            "action_l1/all_masked",
            "action_l1",
            {"pred": act_p, "target": act_t, "mask": np.zeros(8, bool)},
            {},
        ),
    ]
    # Cases that make common porting slips visible (docs/parity.md): norms below the epsilons
    # (a wrong epsilon or torch's old max(‖a‖·‖b‖, eps) form changes the value), a drift spread
    # far below 1 but above 1e-12, and an asymmetric similarity (a transposed sim is caught).
    tiny_a, tiny_b = a.copy(), b.copy()
    tiny_a[:4] *= 1e-10
    tiny_b[4:8] *= 1e-10
    tiny_x = x_t.copy()
    tiny_x[:4] *= 1e-14
    cases += [
        Case("cosine/tiny_norms", "cosine", {"a": tiny_a, "b": tiny_b}, {}),
        Case(
            "instruction_relevance/tiny_norms",
            "instruction_relevance",
            {"x": tiny_x, "c": c, "c_mask": c_mask},
            {},
        ),
        Case(
            "sdg_factor/tiny_spread",
            "sdg_factor",
            {"r_t": np.zeros(n, np.float32), "r_tT": (1e-7 * r_tT).astype(np.float32)},
            {"tau": 1.0, "delta": 0.25, "tau_gain": None},
        ),
        Case(
            "mutual_neighbors/asymmetric",
            "mutual_neighbors",
            {"sim": _np_cos_matrix(a, b)},
            {"k": 4, "m": 3},
        ),
    ]
    return cases


def run_case(case: Case) -> dict[str, np.ndarray]:
    """Evaluate a case with this package. Returns its named outputs."""
    i, p = case.inputs, case.params
    f = case.function
    if f == "kmeans":
        key = jax.random.wrap_key_data(jnp.asarray(i["key"], jnp.uint32))
        assign, centroids = losses.kmeans(i["x"], p["num_clusters"], key, iters=p["iters"])
        return {"assign": np.asarray(assign), "centroids": np.asarray(centroids)}
    if f == "mutual_neighbors":
        return {"neighbors": np.asarray(losses.mutual_neighbors(i["sim"], p["k"], p["m"]))}
    if f == "mc_loss":
        out = losses.mc_loss(i["pred"], i["target"], p["k"], p["m"], p["tau_c"], logits=p["logits"])
        return {"loss": np.asarray(out)}
    if f == "action_l1":
        return {"loss": np.asarray(losses.action_l1(i["pred"], i["target"], i.get("mask")))}
    fn = getattr(losses, f)
    out = np.asarray(fn(**i, **p))
    return {"loss" if out.ndim == 0 else "out": out}


def _case_file(name: str) -> str:
    return name.replace("/", "__") + ".npz"


def export(directory: str) -> dict:
    """Write every case as `<name>.npz` (inputs as `in.<name>`, outputs as `out.<name>`) plus
    `manifest.json`. Returns the manifest."""
    os.makedirs(directory, exist_ok=True)
    entries = []
    for case in build_cases():
        outputs = run_case(case)
        arrays = {f"in.{k}": np.asarray(v) for k, v in case.inputs.items()}
        arrays.update({f"out.{k}": v for k, v in outputs.items()})
        file = _case_file(case.name)
        fileio.write_atomic(os.path.join(directory, file), lambda f: np.savez(f, **arrays))
        entries.append(
            {
                "name": case.name,
                "function": case.function,
                "file": file,
                "inputs": {
                    k: {"dtype": str(np.asarray(v).dtype), "shape": list(np.shape(v))}
                    for k, v in case.inputs.items()
                },
                "params": case.params,
                "outputs": {
                    k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in outputs.items()
                },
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
    fileio.write_json(os.path.join(directory, "manifest.json"), manifest)
    return manifest


def load(directory: str) -> tuple[dict, list[tuple[Case, dict]]]:
    """Read a golden directory: (manifest, [(case, expected outputs)]). No pickle."""
    with open(os.path.join(directory, "manifest.json")) as f:
        manifest = json.load(f)
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise ValueError(
            f"{directory}/manifest.json: expected format {FORMAT!r} version {VERSION}, "
            f"got {manifest.get('format')!r} version {manifest.get('version')!r}"
        )
    cases = []
    for entry in manifest["cases"]:
        with np.load(os.path.join(directory, entry["file"]), allow_pickle=False) as z:
            inputs = {k[3:]: z[k] for k in z.files if k.startswith("in.")}
            expected = {k[4:]: z[k] for k in z.files if k.startswith("out.")}
        cases.append((Case(entry["name"], entry["function"], inputs, entry["params"]), expected))
    return manifest, cases
