"""The committed golden vectors (tests/golden) are reproduced by the code, and are consistent with
the independent NumPy loops of test_losses — so a PyTorch port checked against them is checked
against the SPEC, not just against this implementation."""

import os

import numpy as np
import pytest

from leevla_jax.reference import golden_losses
from test_losses import (
    np_action_l1,
    np_cosine,
    np_lloyd,
    np_mc_loss,
    np_mutual_neighbors,
    np_p2p_loss,
    np_p2p_order,
    np_relevance,
    np_sdg,
    np_seeding,
)

GOLDEN = os.path.join(os.path.dirname(__file__), "golden")
MANIFEST, CASES = golden_losses.load(GOLDEN)


def test_manifest_lists_every_public_loss_function():
    functions = {entry["function"] for entry in MANIFEST["cases"]}
    assert functions == {
        "cosine",
        "kmeans",
        "p2p_order",
        "p2p_loss",
        "mutual_neighbors",
        "mc_loss",
        "dpp_scores",
        "instruction_relevance",
        "sdg_factor",
        "dgdp_weights",
        "action_l1",
    }


def test_inputs_are_regenerated_identically():
    """The generator and the files agree: NumPy-drawn inputs and integers exactly; float inputs
    derived by JAX (the k-means centroids of the p2p_order cases) to a few float32 ulps, since
    XLA:CPU's rounding depends on the CPU's instruction set (1 ulp between an AMD EPYC and the
    Intel Xeon that wrote them)."""
    fresh = {case.name: case for case in golden_losses.build_cases()}
    assert set(fresh) == {case.name for case, _ in CASES}
    for case, _ in CASES:
        for name, value in case.inputs.items():
            got = fresh[case.name].inputs[name]
            if value.dtype.kind == "f":
                np.testing.assert_allclose(got, value, rtol=1e-6, atol=1e-6, err_msg=case.name)
            else:
                np.testing.assert_array_equal(got, value, err_msg=case.name)


@pytest.mark.parametrize("case,expected", CASES, ids=[c.name for c, _ in CASES])
def test_code_reproduces_golden(case, expected):
    got = golden_losses.run_case(case)
    assert set(got) == set(expected)
    for name, value in expected.items():
        assert got[name].dtype == value.dtype, (case.name, name)
        if value.dtype.kind in "biu":
            np.testing.assert_array_equal(got[name], value, err_msg=case.name)
        else:
            np.testing.assert_allclose(
                got[name],
                value,
                rtol=golden_losses.RTOL,
                atol=golden_losses.ATOL,
                err_msg=case.name,
            )
        assert np.all(np.isfinite(value.astype(np.float64))), case.name


def _numpy(case):
    i, p = case.inputs, case.params
    f = case.function
    if f == "cosine":
        return {"out": np_cosine(i["a"], i["b"])}
    if f == "kmeans":
        init, _ = np_seeding(i["x"], i["uniforms"])
        assign, centroids = np_lloyd(i["x"], init, p["iters"])
        return {"assign": assign, "centroids": centroids}
    if f == "p2p_order":
        return {"out": np_p2p_order(i["x"], i["assign"], i["centroids"])}
    if f == "p2p_loss":
        return {"loss": np_p2p_loss(i["pred"], i["target"], i["assign"], i["beta"], p["alpha"])}
    if f == "mutual_neighbors":
        return {"neighbors": np_mutual_neighbors(i["sim"], p["k"], p["m"])}
    if f == "mc_loss":
        return {"loss": np_mc_loss(i["pred"], i["target"], p["k"], p["m"], p["tau_c"], p["logits"])}
    if f == "dpp_scores":
        return {"out": np.clip(1 - np_cosine(i["v_t"], i["v_tT"]), 0, 2)}
    if f == "instruction_relevance":
        return {"out": np_relevance(i["x"], i["c"], i["c_mask"])}
    if f == "sdg_factor":
        return {"out": np_sdg(i["r_t"], i["r_tT"], p["tau"], p["delta"], p["tau_gain"])}
    if f == "dgdp_weights":
        return {"out": 1 / (1 + np.exp(-i["omega"] * i["theta"]))}
    if f == "action_l1":
        return {"loss": np_action_l1(i["pred"], i["target"], i.get("mask"))}
    raise AssertionError(f)


@pytest.mark.parametrize("case,expected", CASES, ids=[c.name for c, _ in CASES])
def test_golden_agrees_with_numpy_loops(case, expected):
    for name, value in _numpy(case).items():
        value = np.asarray(value)
        if value.dtype.kind in "biu":
            np.testing.assert_array_equal(expected[name], value, err_msg=case.name)
        else:
            np.testing.assert_allclose(
                expected[name], value, rtol=1e-4, atol=1e-5, err_msg=case.name
            )


def test_export_round_trip(tmp_path):
    golden_losses.export(str(tmp_path))
    manifest, cases = golden_losses.load(str(tmp_path))
    assert len(cases) == len(CASES)
    (tmp_path / "manifest.json").write_text(
        '{"format": "leevla-golden", "version": 99, "cases": []}'
    )
    with pytest.raises(ValueError, match="version"):
        golden_losses.load(str(tmp_path))
