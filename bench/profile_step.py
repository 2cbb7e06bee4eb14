"""Where the `mini` train step's time goes: each component jitted on its own (medians over
repeats, compile excluded), beside the whole step, in one process.

    python -m bench.profile_step --scale mini --batch-size 16 --repeats 7 [--model-config F]
    python -m bench.profile_step ... --mjx-flag     # the same under the MJX XLA flag (SPEC §9)

Components (forward + backward where the step differentiates them, forward only where the step
stops gradients): augmentation; E_v on the 2B online images (fwd+bwd) and on the 4B target
images (EMA encoder, fwd); projector (fwd+bwd on the online tokens, fwd on the targets);
backbone; action head + L1; Future Feature Decoder; k-means + P2P order; P2P; MC; DGDP (θ, r, ω,
β); AdamW + EMA update; the whole jitted step; and batch assembly from an HDF5 cache (--data).
The parts are timed separately, so their sum differs from the step (XLA fuses across them).
Prints one JSON object; `--out F` also writes it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _parse(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scale", default="mini")
    p.add_argument("--model-config", default=None, help="ModelConfig JSON (a run's config.json)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--tokens", type=int, default=48)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--data", default=None, help="an HDF5 suite folder: also time batch assembly")
    p.add_argument("--mjx-flag", action="store_true", help="set the MJX XLA flag first")
    p.add_argument("--out", default=None)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = _parse(argv)
    if args.mjx_flag:
        from envs.xla import set_mjx_flag

        set_mjx_flag()
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from bench.bench_train_step import make_batch
    from leevla_jax import losses
    from leevla_jax.config import TRAIN_DEFAULTS, get_scale, model_config_from_file
    from leevla_jax.model import LEEVLA
    from leevla_jax.training import create_train_state, make_train_step
    from leevla_jax.training.augment import augment_batch
    from leevla_jax.training.state import ema_update, make_optimizer

    mc = model_config_from_file(args.model_config) if args.model_config else get_scale(args.scale)
    tc = TRAIN_DEFAULTS[args.scale]
    aux = tc.aux_loss_config()
    b = args.batch_size
    batch = jax.device_put(make_batch(mc, b, args.tokens))
    state = create_train_state(mc, tc, jax.random.key(0), args.tokens)
    params, tparams = state.params, state.target_params
    model = LEEVLA(mc)
    key = jax.random.key(1)

    def ap(p, *a, method):
        return model.apply({"params": p}, *a, method=method)

    img = jax.jit(augment_batch, static_argnums=2)(batch, key, tc)
    av, wr = img["agentview_rgb"], img["eye_in_hand_rgb"]
    f_t = jax.jit(lambda p: ap(p, av, wr, method=LEEVLA.encode))(params)
    out = jax.jit(
        lambda p: ap(
            p, f_t, batch["proprio"], batch["tokens"], batch["token_mask"], method=LEEVLA.forward
        )
    )(params)
    av2 = jnp.concatenate([av, img["future_agentview_rgb"]])
    wr2 = jnp.concatenate([wr, img["future_eye_in_hand_rgb"]])
    v = jax.jit(lambda p: ap({"vision": p}, av2, wr2, method=LEEVLA.encode))(tparams)  # [2B, N, d0]
    v_t, v_tT = v[:b], v[b:]
    structure = jax.jit(lambda v, k: losses.p2p_structure(v, k, aux))(v_tT, key)
    x = jax.jit(lambda p: ap(p, v, method=LEEVLA.project))(params)
    lang = jax.jit(lambda p: ap(p, batch["tokens"], method=LEEVLA.embed_tokens))(params)
    lmask = batch["token_mask"].astype(bool)
    pred = jax.jit(
        lambda p: ap(
            p,
            out["action_hidden"],
            out["vision_hidden"],
            structure["perm"],
            method=LEEVLA.predict_future,
        )
    )(params)

    def grad_of(fn):
        """fwd+bwd of sum(fn(params)) w.r.t. params."""
        return jax.jit(jax.grad(lambda p: jnp.sum(fn(p))))

    def with_sub(p, name):
        return {name: p}

    tx = make_optimizer(tc)
    grads = jax.tree_util.tree_map(jnp.ones_like, params)

    def opt(p, o, g, t):
        u, o = tx.update(g, o, p)
        p = optax.apply_updates(p, u)
        return p, o, ema_update(t, p["vision"], tc.ema_decay)

    def dgdp(v_t, v_tT, x_t, x_tT):
        return losses.dgdp_batch(v_t, v_tT, x_t, x_tT, lang, lmask, aux)

    parts = {
        "augment": (jax.jit(augment_batch, static_argnums=2), (batch, key, tc)),
        "vision_online_fwd_bwd": (
            grad_of(lambda p: ap(with_sub(p, "vision"), av, wr, method=LEEVLA.encode)),
            (params["vision"],),
        ),
        "vision_target_fwd": (
            jax.jit(lambda p: ap({"vision": p}, av2, wr2, method=LEEVLA.encode)),
            (tparams,),
        ),
        "projector_fwd_bwd": (
            grad_of(lambda p: ap(with_sub(p, "projector"), f_t, method=LEEVLA.project)),
            (params["projector"],),
        ),
        "projector_target_fwd": (jax.jit(lambda p: ap(p, v, method=LEEVLA.project)), (params,)),
        "backbone_and_head_fwd_bwd": (
            grad_of(
                lambda p: ap(
                    p,
                    f_t,
                    batch["proprio"],
                    batch["tokens"],
                    batch["token_mask"],
                    method=LEEVLA.forward,
                )["actions"]
            ),
            (params,),
        ),
        "action_head_fwd_bwd": (
            grad_of(
                lambda p: model.apply(
                    {"params": p}, out["action_hidden"], method=lambda m, h: m.action_head(h)
                )
            ),
            (params,),
        ),
        "decoder_fwd_bwd": (
            grad_of(
                lambda p: ap(
                    p,
                    out["action_hidden"],
                    out["vision_hidden"],
                    structure["perm"],
                    method=LEEVLA.predict_future,
                )
            ),
            (params,),
        ),
        "kmeans_p2p_order": (jax.jit(lambda v, k: losses.p2p_structure(v, k, aux)), (v_tT, key)),
        # Targets and clusters as arguments, not closed-over constants: XLA would fold the
        # stop-gradient half (the k-NN graph) at compile time.
        "p2p_fwd_bwd": (
            jax.jit(
                jax.grad(
                    lambda pr, t, a: jnp.mean(
                        jax.vmap(losses.p2p_loss)(pr, t, a, jnp.ones(t.shape[:2]))
                    )
                )
            ),
            (pred, v_tT, structure["assign"]),
        ),
        "mc_fwd_bwd": (
            jax.jit(
                jax.grad(
                    lambda pr, t: jnp.mean(
                        jax.vmap(lambda a, tt: losses.mc_loss(a, tt, aux.k, aux.m, aux.tau_c))(
                            pr, t
                        )
                    )
                )
            ),
            (pred, v_tT),
        ),
        "dgdp_fwd": (jax.jit(dgdp), (v_t, v_tT, x[:b], x[b:])),
        "adamw_ema": (jax.jit(opt), (params, state.opt_state, grads, tparams)),
    }
    step = make_train_step(mc, tc)
    parts["full_train_step"] = (lambda s, bt, k: step(s, bt, k)[1], (state, batch, key))

    def timeit(fn, a):
        jax.block_until_ready(fn(*a))  # compile + warm
        ts = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            jax.block_until_ready(fn(*a))
            ts.append(time.perf_counter() - t)
        return float(np.median(ts)) * 1e3

    result = {
        "model": mc.name,
        "batch_size": b,
        "tokens": args.tokens,
        "seq_len": mc.seq_len(args.tokens),
        "mjx_flag": args.mjx_flag,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "repeats": args.repeats,
        "ms": {},
    }
    for name, (fn, a) in parts.items():
        result["ms"][name] = round(timeit(fn, a), 2)
        print(f"{name:28s} {result['ms'][name]:9.2f} ms", file=sys.stderr, flush=True)
    # The backbone alone = (backbone + head) - head.
    result["ms"]["backbone_fwd_bwd_derived"] = round(
        result["ms"]["backbone_and_head_fwd_bwd"] - result["ms"]["action_head_fwd_bwd"], 2
    )
    if args.data:
        from leevla_jax.data import LiberoDataset, LoaderConfig

        ds = LiberoDataset(
            args.data,
            LoaderConfig(chunk=mc.chunk, image_size=mc.image_size),
        )
        rng = np.random.default_rng(0)
        ts = []
        for _ in range(args.repeats * 3):
            idx = np.sort(rng.choice(ds.num_frames, b, replace=False))
            t = time.perf_counter()
            ds.get_batch(idx)
            ts.append(time.perf_counter() - t)
        result["ms"]["batch_assembly"] = round(float(np.median(ts)) * 1e3, 2)
    result["load_avg_1m"] = os.getloadavg()[0]
    print(json.dumps(result))
    if args.out:
        from leevla_jax import fileio

        fileio.write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
