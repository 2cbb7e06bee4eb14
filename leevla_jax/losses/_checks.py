"""Trace-time argument checks: a wrong shape or dtype fails loudly, naming the argument."""

from __future__ import annotations

import jax.numpy as jnp


def check_array(name: str, x, ndim: int, *, kind: str = "float", shape=None) -> None:
    """Raise ValueError/TypeError naming `name` unless `x` has `ndim` axes and a dtype of `kind`.

    kind: "float" (any floating dtype), "int" (any integer dtype), "bool".
    shape: optional tuple; None entries are free.
    """
    x_shape = jnp.shape(x)
    if len(x_shape) != ndim:
        raise ValueError(f"{name}: expected {ndim} axes, got shape {tuple(x_shape)}")
    dtype = jnp.result_type(x)
    ok = {
        "float": jnp.issubdtype(dtype, jnp.floating),
        "int": jnp.issubdtype(dtype, jnp.integer),
        "bool": dtype == jnp.bool_,
    }[kind]
    if not ok:
        raise TypeError(f"{name}: expected a {kind} array, got dtype {dtype}")
    if shape is not None:
        for axis, (want, got) in enumerate(zip(shape, x_shape)):
            if want is not None and want != got:
                raise ValueError(
                    f"{name}: expected size {want} on axis {axis}, got shape {tuple(x_shape)}"
                )


def check_same_shape(name_a: str, a, name_b: str, b) -> None:
    if jnp.shape(a) != jnp.shape(b):
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape, got "
            f"{tuple(jnp.shape(a))} and {tuple(jnp.shape(b))}"
        )


def check_positive(name: str, value) -> None:
    if isinstance(value, (int, float)) and not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")
