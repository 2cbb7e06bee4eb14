"""`python -m leevla_jax.reference check DIR --impl MODULE`: check another implementation (a
PyTorch LEEVLA) against the golden vectors in DIR (SPEC §8; format and the impl's function
signatures in docs/parity.md).

Suites (each with its own manifest):
    losses   DIR/manifest.json          forward values of every SPEC §2 function
    grads    DIR/grads/manifest.json    gradients (stop-gradients show up here)
    model    DIR/model/manifest.json    tiny-scale model: per-module outputs, actions, losses

Every (case, output) pair becomes one row: max abs error, max rel error, tolerance, PASS/FAIL.
A missing or corrupt file, a format/version mismatch, a missing impl function or an exception in
the impl gives an ERROR row with a one-line message instead of a traceback. Exit status 1 when
any row is not PASS. torch is imported lazily: only `check` needs it.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import math
import os
import sys
import traceback
import zipfile

import numpy as np

SUITES = ("losses", "grads", "model")
# Versions this checker understands, per suite (docs/parity.md: a checker refuses the others).
FORMATS = {
    "losses": ("leevla-golden", 1),
    "grads": ("leevla-golden-grads", 1),
    "model": ("leevla-golden-model", 1),
}
MANIFESTS = {
    "losses": "manifest.json",
    "grads": os.path.join("grads", "manifest.json"),
    "model": os.path.join("model", "manifest.json"),
}


class CheckError(Exception):
    """An error that becomes one ERROR row (message shown as is)."""


@dataclasses.dataclass
class Row:
    suite: str
    item: str
    status: str  # "PASS", "FAIL" or "ERROR"
    max_abs: float | None = None
    max_rel: float | None = None
    rtol: float | None = None
    atol: float | None = None
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "PASS"


# --------------------------------------------------------------------------------------------
# Loading the implementation and the files
# --------------------------------------------------------------------------------------------


def load_impl(spec: str):
    """An importable module name (`my_port.parity`) or a path to a .py file / package folder."""
    if spec.endswith(".py") or os.sep in spec or os.path.isdir(spec):
        path = os.path.abspath(spec)
        if os.path.isdir(path):
            path = os.path.join(path, "__init__.py")
        if not os.path.isfile(path):
            raise CheckError(f"--impl {spec!r}: no such file {path}")
        name = (
            "_leevla_impl_"
            + os.path.splitext(
                os.path.basename(os.path.dirname(path) if path.endswith("__init__.py") else path)
            )[0]
        )
        module_spec = importlib.util.spec_from_file_location(
            name,
            path,
            submodule_search_locations=[os.path.dirname(path)]
            if path.endswith("__init__.py")
            else None,
        )
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        try:
            module_spec.loader.exec_module(module)
        except Exception as e:  # noqa: BLE001 - reported, not raised
            del sys.modules[name]
            raise CheckError(f"--impl {spec!r}: importing it raised {_one_line(e)}") from None
        return module
    try:
        return importlib.import_module(spec)
    except Exception as e:  # noqa: BLE001
        raise CheckError(f"--impl {spec!r}: cannot import it: {_one_line(e)}") from None


def _one_line(e: BaseException) -> str:
    """`Type: message (at file:line in function)` on one line; the frame is the innermost one
    outside installed libraries, the standard library and this checker: the impl's own line."""
    tb = traceback.extract_tb(e.__traceback__)
    library = (
        os.path.dirname(os.__file__),
        "site-packages",
        "dist-packages",
        "<frozen",
        os.path.dirname(os.path.abspath(__file__)),
    )  # and this checker itself
    own = [f for f in tb if not any(part in f.filename for part in library)]
    frame = own[-1] if own else None
    where = (
        f" (at {os.path.basename(frame.filename)}:{frame.lineno} in {frame.name})" if frame else ""
    )
    msg = " ".join(str(e).split())
    if len(msg) > 300:
        msg = msg[:300] + "..."
    return f"{type(e).__name__}: {msg}{where}"


def read_manifest(directory: str, suite: str) -> dict:
    path = os.path.join(directory, MANIFESTS[suite])
    if not os.path.isfile(path):
        raise CheckError(
            f"{path}: missing (write it with `python -m leevla_jax.reference export "
            f"{directory}`, or leave the suite out with --suites)"
        )
    try:
        with open(path) as f:
            manifest = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckError(f"{path}: not valid JSON ({_one_line(e)})") from None
    want_format, want_version = FORMATS[suite]
    if (
        not isinstance(manifest, dict)
        or manifest.get("format") != want_format
        or manifest.get("version") != want_version
    ):
        got = (
            manifest
            if not isinstance(manifest, dict)
            else f"format {manifest.get('format')!r} version {manifest.get('version')!r}"
        )
        raise CheckError(
            f"{path}: this checker reads format {want_format!r} version "
            f"{want_version}, the file says {got}"
        )
    listing = "items" if suite == "model" else "cases"
    if not isinstance(manifest.get(listing), list):
        raise CheckError(f"{path}: no {listing!r} list")
    return manifest


def read_npz(path: str) -> dict[str, np.ndarray]:
    if not os.path.isfile(path):
        raise CheckError(f"{path}: missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise CheckError(f"{path}: unreadable ({_one_line(e)})") from None


def _torch():
    try:
        import torch
    except ImportError:
        raise CheckError(
            "torch is not installed (pip install torch==2.13.0, or the project's `.[torch]` extra)"
        ) from None
    return torch


def to_torch(x: np.ndarray):
    torch = _torch()
    return torch.from_numpy(np.array(x, copy=True))


def to_numpy(x, what: str) -> np.ndarray:
    torch = _torch()
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, (bool, int, float, np.ndarray, np.generic)):
        return np.asarray(x)
    raise CheckError(f"{what}: expected a torch.Tensor, got {type(x).__name__}")


def impl_function(impl, name: str):
    fn = getattr(impl, name, None)
    if not callable(fn):
        raise CheckError(f"the impl {getattr(impl, '__name__', impl)!r} has no function {name!r}")
    return fn


# --------------------------------------------------------------------------------------------
# Comparison
# --------------------------------------------------------------------------------------------


def compare(suite, item, got, expected, rtol, atol) -> Row:
    """Exact for integer/bool outputs; |got − exp| ≤ atol + rtol·|exp| elementwise for floats
    (numpy.allclose). Reported: max_abs = max |got − exp|, max_rel = max_abs / max |exp|
    (normwise: an elementwise ratio on entries near 0 is rounding noise)."""
    row = Row(suite, item, "FAIL", rtol=rtol, atol=atol)
    got = np.asarray(got)
    if got.shape != expected.shape:
        row.message = f"shape {list(got.shape)}, expected {list(expected.shape)}"
        return row
    exact = expected.dtype.kind in "biu"
    if exact and got.dtype.kind not in "biu":
        kind = "a bool" if expected.dtype.kind == "b" else "an integer"
        row.message = f"dtype {got.dtype}, expected {kind} output"
        return row
    if expected.dtype.kind == "b" and got.dtype.kind != "b":
        row.message = f"dtype {got.dtype}, expected bool"
        return row
    g, e = got.astype(np.float64), expected.astype(np.float64)
    diff = np.abs(g - e)
    if diff.size and not np.all(np.isfinite(g)):
        row.message = f"{int(np.sum(~np.isfinite(g)))} non-finite values"
        row.max_abs = math.inf
        return row
    row.max_abs = float(diff.max()) if diff.size else 0.0
    scale = float(np.abs(e).max()) if e.size else 0.0
    row.max_rel = row.max_abs / scale if scale > 0 else (0.0 if row.max_abs == 0 else math.inf)
    if exact:
        bad = int(np.sum(g != e))
        row.status = "PASS" if bad == 0 else "FAIL"
        row.rtol = row.atol = 0.0
        if bad:
            row.message = f"{bad} of {e.size} elements differ"
        return row
    bad = int(np.sum(diff > atol + rtol * np.abs(e)))
    row.status = "PASS" if bad == 0 else "FAIL"
    if bad:
        row.message = f"{bad} of {e.size} elements outside tolerance"
    return row


# --------------------------------------------------------------------------------------------
# Suites
# --------------------------------------------------------------------------------------------


def _case_rows(suite, directory, entry, evaluate):
    """Load one case file, evaluate the impl on it, compare every stored output."""
    name = entry.get("name", entry.get("file", "?"))
    rtol, atol = float(entry.get("rtol", 1e-5)), float(entry.get("atol", 1e-5))
    try:
        arrays = read_npz(os.path.join(directory, entry["file"]))
        inputs = {k[3:]: v for k, v in arrays.items() if k.startswith("in.")}
        expected = {k[4:]: v for k, v in arrays.items() if k.startswith("out.")}
        extra = {k: v for k, v in arrays.items() if not k.startswith(("in.", "out."))}
        if not expected:
            raise CheckError(f"{entry['file']}: holds no 'out.*' arrays")
        got = evaluate(entry, inputs, extra)
    except CheckError as e:
        return [Row(suite, name, "ERROR", message=str(e))]
    except KeyError as e:
        return [Row(suite, name, "ERROR", message=f"manifest entry lacks {e}")]
    except Exception as e:  # noqa: BLE001 - an exception in the impl is a result, not a crash
        return [Row(suite, name, "ERROR", message=f"the impl raised {_one_line(e)}")]
    rows = []
    for out_name, value in expected.items():
        item = f"{name}:{out_name}"
        if out_name not in got:
            rows.append(Row(suite, item, "ERROR", message="the impl returned no such output"))
            continue
        try:
            rows.append(compare(suite, item, to_numpy(got[out_name], item), value, rtol, atol))
        except CheckError as e:
            rows.append(Row(suite, item, "ERROR", message=str(e)))
    return rows


def call_loss(impl, function, t, params):
    """Call the impl's SPEC §2 function the way docs/parity.md documents. t: torch inputs by
    argument name (the JAX-only `key` of kmeans is dropped)."""
    fn = impl_function(impl, function)
    t = {k: v for k, v in t.items() if k != "key"}
    p = dict(params)
    if function == "kmeans":
        return fn(t["x"], p["num_clusters"], t["uniforms"], iters=p["iters"])
    if function == "mutual_neighbors":
        return fn(t["sim"], p["k"], p["m"])
    if function == "mc_loss":
        return fn(t["pred"], t["target"], p["k"], p["m"], p["tau_c"], logits=p["logits"])
    if function == "action_l1":
        return fn(t["pred"], t["target"], t.get("mask"))
    return fn(**t, **p)


def _named_outputs(function, value, expected_names):
    if function == "kmeans":
        if not isinstance(value, (tuple, list)) or len(value) != 2:
            raise CheckError("kmeans must return (assign, centroids)")
        return {"assign": value[0], "centroids": value[1]}
    if function == "mutual_neighbors":
        return {"neighbors": value}
    return {"loss" if "loss" in expected_names else "out": value}


def check_losses(directory, impl):
    manifest = read_manifest(directory, "losses")

    def evaluate(entry, inputs, _):
        tensors = {k: to_torch(v) for k, v in inputs.items()}
        value = call_loss(impl, entry["function"], tensors, entry.get("params", {}))
        return _named_outputs(entry["function"], value, entry.get("outputs", {"out": 0}))

    rows = []
    for entry in manifest["cases"]:
        rows += _case_rows("losses", directory, entry, evaluate)
    return rows


def check_grads(directory, impl):
    torch = _torch()
    sub = os.path.join(directory, "grads")
    manifest = read_manifest(directory, "grads")

    def evaluate(entry, inputs, extra):
        leaves = {k: to_torch(inputs[k]).requires_grad_(True) for k in entry["wrt"]}
        tensors = {k: to_torch(v) for k, v in inputs.items()}
        tensors.update(leaves)
        f = entry["function"]
        value = call_loss(impl, f, tensors, entry.get("params", {}))
        if not isinstance(value, torch.Tensor):
            raise CheckError(f"{f} returned {type(value).__name__}, expected a torch.Tensor")
        if "cotangent.out" in extra:
            objective = (value * to_torch(extra["cotangent.out"])).sum()
        else:
            objective = value
        if objective.requires_grad:
            objective.backward()
        out = {"loss" if value.ndim == 0 else "out": value}
        for k, leaf in leaves.items():  # no gradient reached it (stop-gradient): zeros
            out[f"grad.{k}"] = leaf.grad if leaf.grad is not None else torch.zeros_like(leaf)
        return out

    rows = []
    for entry in manifest["cases"]:
        rows += _case_rows("grads", sub, entry, evaluate)
    return rows


# --------------------------------------------------------------------------------------------


def check_model(directory, impl):
    """The model suite: build_model(params, config) once, then one call per item (the method
    name, positional inputs and keyword arguments come from the manifest)."""
    sub = os.path.join(directory, "model")
    manifest = read_manifest(directory, "model")
    models: dict = {}

    def model_for(name):
        """The impl's model for the manifest's main model (name None) or an extra model; built
        once. Raises CheckError."""
        if name not in models:
            spec = manifest if name is None else manifest.get("extra_models", {}).get(name)
            if spec is None:
                raise CheckError(f"manifest.json: unknown model {name!r}")
            try:
                flat = read_safetensors(os.path.join(sub, spec["params"]["file"]))
                missing = sorted(set(spec["params"]["keys"]) - set(flat))
                if missing:
                    raise CheckError(
                        f"{spec['params']['file']} lacks {len(missing)} keys, e.g. {missing[:3]}"
                    )
                build = impl_function(impl, "build_model")
                try:
                    models[name] = build({k: to_torch(v) for k, v in flat.items()}, spec["config"])
                except Exception as e:  # noqa: BLE001
                    raise CheckError(f"build_model raised {_one_line(e)}") from None
            except CheckError as e:
                models[name] = e
        if isinstance(models[name], CheckError):
            raise models[name]
        return models[name]

    rows = []
    try:
        model_for(None)
    except CheckError as e:  # nothing can be checked without the main model
        return [Row("model", "(build_model)", "ERROR", message=str(e))]

    for entry in manifest["items"]:
        name = entry["name"]
        try:
            arrays = read_safetensors(os.path.join(sub, entry["file"]))
            inputs = {k[3:]: v for k, v in arrays.items() if k.startswith("in.")}
            expected = {k[4:]: v for k, v in arrays.items() if k.startswith("out.")}
            model = model_for(entry.get("model"))
            method = getattr(model, entry["method"], None)
            if not callable(method):
                raise CheckError(f"the impl's model has no method {entry['method']!r}")
            args = []
            for a in entry["args"]:
                if a == "batch":
                    args.append(
                        {k[6:]: to_torch(v) for k, v in inputs.items() if k.startswith("batch.")}
                    )
                else:
                    args.append(to_torch(inputs[a]))
            kwargs = dict(entry.get("kwargs", {}))
            try:
                got = method(*args, **kwargs)
            except Exception as e:  # noqa: BLE001
                raise CheckError(f"the impl raised {_one_line(e)}") from None
            if not isinstance(got, dict):
                got = {"out": got}
        except CheckError as e:
            rows.append(Row("model", name, "ERROR", message=str(e)))
            continue
        except KeyError as e:
            rows.append(Row("model", name, "ERROR", message=f"{entry.get('file')}: lacks {e}"))
            continue
        for out_name, value in expected.items():
            item = f"{name}:{out_name}"
            tol = entry["outputs"].get(out_name, {})
            if out_name not in got:
                rows.append(Row("model", item, "ERROR", message="the impl returned no such output"))
                continue
            try:
                rows.append(
                    compare(
                        "model",
                        item,
                        to_numpy(got[out_name], item),
                        value,
                        float(tol.get("rtol", 1e-4)),
                        float(tol.get("atol", 0.0)),
                    )
                )
            except CheckError as e:
                rows.append(Row("model", item, "ERROR", message=str(e)))
    return rows


def read_safetensors(path: str) -> dict[str, np.ndarray]:
    try:
        import safetensors.numpy
    except ImportError:
        raise CheckError("the model suite needs the safetensors package") from None

    if not os.path.isfile(path):
        raise CheckError(f"{path}: missing")
    try:
        return safetensors.numpy.load_file(path)
    except Exception as e:  # noqa: BLE001 - safetensors raises its own error types
        raise CheckError(f"{path}: unreadable ({_one_line(e)})") from None


CHECKERS = {"losses": check_losses, "grads": check_grads, "model": check_model}


def check_directory(directory: str, impl, suites=SUITES) -> list[Row]:
    """All rows for `impl` (a module object) on the golden vectors in `directory`."""
    rows = []
    for suite in suites:
        try:
            rows += CHECKERS[suite](directory, impl)
        except CheckError as e:
            rows.append(Row(suite, "(suite)", "ERROR", message=str(e)))
    return rows


def format_table(rows: list[Row]) -> str:
    def num(x):
        return "-" if x is None else ("inf" if x == math.inf else f"{x:.2e}")

    header = ("suite", "item", "max abs", "max rel", "rtol", "atol", "result")
    body = [
        (
            r.suite,
            r.item,
            num(r.max_abs),
            num(r.max_rel),
            num(r.rtol),
            num(r.atol),
            r.status + (f"  {r.message}" if r.message else ""),
        )
        for r in rows
    ]
    widths = [
        max(len(h), *(len(b[i]) for b in body)) if body else len(h)
        for i, h in enumerate(header[:-1])
    ]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header[:-1], widths)) + "  " + header[-1]]
    lines += ["  ".join(c.ljust(w) for c, w in zip(b[:-1], widths)) + "  " + b[-1] for b in body]
    n_ok = sum(r.ok for r in rows)
    lines.append(
        f"{n_ok}/{len(rows)} passed"
        + ("" if n_ok == len(rows) else f", {len(rows) - n_ok} failed or errored")
    )
    return "\n".join(lines)


def main(directory: str, impl_spec: str, suites=SUITES, out=sys.stdout) -> int:
    if not os.path.isdir(directory):
        print(f"check: {directory}: no such directory", file=out)
        return 1
    try:
        _torch()
        impl = load_impl(impl_spec)
    except CheckError as e:
        print(f"check: {e}", file=out)
        return 1
    rows = check_directory(directory, impl, suites)
    print(format_table(rows), file=out)
    return 0 if rows and all(r.ok for r in rows) else 1
