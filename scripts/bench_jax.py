#!/usr/bin/env python3
"""The peer side of `cargo bench -p policies --bench learning`: the same networks in JAX on the
CPU, jitted, with AdamW written out (no optax). Prints `name ms` lines like the Rust bench; with
`--serve`, sets every measure up and warms it, prints `ready`, then answers each line `NAME RUNS`
on standard input with `NAME MS` (the median of RUNS calls), as the Rust bench does with
LEARNING_BENCH_SERVE=1.

Needs `pip install jax`. Run through scripts/bench_learning.sh, which pins both sides to the same
threads and asks them in turn.
"""
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

rng = np.random.default_rng(0)


def warm_up(f, warmup):
    for _ in range(warmup):
        jax.block_until_ready(f())


def median_ms(f, warmup, runs):
    warm_up(f, warmup)
    samples = []
    for _ in range(runs):
        start = time.perf_counter()
        jax.block_until_ready(f())
        samples.append((time.perf_counter() - start) * 1000.0)
    return sorted(samples)[runs // 2]


SERVE = "--serve" in sys.argv
measures = {}


def measure(name, f, warmup, runs):
    """Prints the median of `runs` calls of `f` after `warmup`; with --serve, warms `f` up and
    keeps it for the requests instead."""
    if SERVE:
        warm_up(f, warmup)
        measures[name] = f
    else:
        print(f"{name} {median_ms(f, warmup, runs):.2f}")


def serve():
    print("ready", flush=True)
    for line in sys.stdin:
        name, runs = line.split()
        print(f"{name} {median_ms(measures[name], 0, int(runs)):.2f}", flush=True)


def normal(*shape, std=1.0):
    return jnp.asarray(rng.normal(0.0, std, shape), jnp.float32)


def adamw(params, grads, state, lr, b1=0.95, b2=0.999, eps=1e-8, wd=1e-6):
    m, v, t = state
    t = t + 1
    m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, m, grads)
    v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, v, grads)
    params = jax.tree.map(
        lambda p, m, v: p * (1 - lr * wd) - lr * (m / (1 - b1**t)) / (jnp.sqrt(v / (1 - b2**t)) + eps), params, m, v
    )
    return params, (m, v, t)


def adam_state(params):
    zeros = jax.tree.map(jnp.zeros_like, params)
    return (zeros, zeros, 0)


def conv2d(x, w, stride, pad):
    return jax.lax.conv_general_dilated(x, w, (stride, stride), [(pad, pad), (pad, pad)], dimension_numbers=("NCHW", "OIHW", "NCHW"))


def conv1d(x, w, b, stride=1, pad=None):
    k = w.shape[-1]
    pad = k // 2 if pad is None else pad
    y = jax.lax.conv_general_dilated(x, w, (stride,), [(pad, pad)], dimension_numbers=("NCH", "OIH", "NCH"))
    return y + b[None, :, None]


def mish(x):
    return x * jnp.tanh(jax.nn.softplus(x))


def group_norm(x, gamma, beta, groups, eps=1e-5):
    b, c = x.shape[:2]
    g = x.reshape(b, groups, -1)
    mean = g.mean(-1, keepdims=True)
    var = g.var(-1, keepdims=True)
    x = ((g - mean) / jnp.sqrt(var + eps)).reshape(x.shape)
    shape = (1, c) + (1,) * (x.ndim - 2)
    return x * gamma.reshape(shape) + beta.reshape(shape)


def groups_for(c):
    return next(g for g in (8, 4, 2, 1) if c % g == 0)


# The reference CNN: 4 stride-2 convolutions, 32-64-128-128 channels, mean pool, linear head.
def cnn_params():
    chans = [3, 32, 64, 128, 128]
    convs = [normal(o, i, 3, 3, std=(2.0 / (i * 9)) ** 0.5) for i, o in zip(chans, chans[1:])]
    return {"convs": convs, "head_w": normal(128, 10, std=0.1), "head_b": jnp.zeros(10)}


def cnn_loss(p, x, y):
    for w in p["convs"]:
        x = jax.nn.relu(conv2d(x, w, 2, 1))
    x = x.mean((2, 3)) @ p["head_w"] + p["head_b"]
    return ((x - y) ** 2).mean()


# The small diffusion policy's U-Net (down dims 32-64-128, kernel 5, FiLM, step MLP), as ours.
def conv_block(i, o, k):
    return {"w": normal(o, i, k, std=(2.0 / (i * k)) ** 0.5), "b": jnp.zeros(o), "g": jnp.ones(o), "beta": jnp.zeros(o)}


def res_block(i, o, cond, k):
    p = {"b1": conv_block(i, o, k), "b2": conv_block(o, o, k), "film_w": normal(cond, 2 * o, std=cond**-0.5), "film_b": jnp.zeros(2 * o)}
    if i != o:
        p["skip_w"], p["skip_b"] = normal(o, i, 1, std=i**-0.5), jnp.zeros(o)
    return p


def apply_conv_block(p, x):
    return mish(group_norm(conv1d(x, p["w"], p["b"]), p["g"], p["beta"], groups_for(p["w"].shape[0])))


def apply_res(p, x, cond):
    h = apply_conv_block(p["b1"], x)
    film = mish(cond) @ p["film_w"] + p["film_b"]
    c = h.shape[1]
    h = h * film[:, :c, None] + film[:, c:, None]
    h = apply_conv_block(p["b2"], h)
    skip = conv1d(x, p["skip_w"], p["skip_b"], pad=0) if "skip_w" in p else x
    return h + skip


def unet_params(action_dim, cond_dim, dims=(32, 64, 128), k=5, s=32):
    cond = s + cond_dim
    all_dims = [action_dim, *dims]
    pairs = list(zip(all_dims, all_dims[1:]))
    p = {"mlp1_w": normal(s, 4 * s, std=s**-0.5), "mlp1_b": jnp.zeros(4 * s), "mlp2_w": normal(4 * s, s, std=(4 * s) ** -0.5), "mlp2_b": jnp.zeros(s)}
    p["down"] = [
        {"r1": res_block(i, o, cond, k), "r2": res_block(o, o, cond, k), **({"rs_w": normal(o, o, 3, std=(o * 3) ** -0.5), "rs_b": jnp.zeros(o)} if n + 1 < len(pairs) else {})}
        for n, (i, o) in enumerate(pairs)
    ]
    last = all_dims[-1]
    p["mid"] = [res_block(last, last, cond, k), res_block(last, last, cond, k)]
    p["up"] = [
        {"r1": res_block(o * 2, i, cond, k), "r2": res_block(i, i, cond, k), "rs_w": normal(i, i, 3, std=(i * 3) ** -0.5), "rs_b": jnp.zeros(i)}
        for (i, o) in reversed(pairs[1:])
    ]
    p["final"] = conv_block(dims[0], dims[0], k)
    p["final_w"], p["final_b"] = normal(action_dim, dims[0], 1, std=dims[0] ** -0.5), jnp.zeros(action_dim)
    return p


def step_embedding(t, dim):
    half = dim // 2
    freqs = jnp.exp(-jnp.log(10000.0) * jnp.arange(half) / (half - 1))
    args = t[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(args), jnp.cos(args)], -1)


def unet(p, sample, t, cond):
    s = p["mlp2_w"].shape[1]
    step = mish(step_embedding(t, s) @ p["mlp1_w"] + p["mlp1_b"]) @ p["mlp2_w"] + p["mlp2_b"]
    cond = jnp.concatenate([step, cond], 1)
    x = jnp.transpose(sample, (0, 2, 1))
    skips = []
    for level in p["down"]:
        x = apply_res(level["r2"], apply_res(level["r1"], x, cond), cond)
        skips.append(x)
        if "rs_w" in level:
            x = conv1d(x, level["rs_w"], level["rs_b"], stride=2, pad=1)
    for block in p["mid"]:
        x = apply_res(block, x, cond)
    for level in p["up"]:
        x = jnp.concatenate([x, skips.pop()], 1)
        x = apply_res(level["r2"], apply_res(level["r1"], x, cond), cond)
        x = conv1d(jnp.repeat(x, 2, axis=-1), level["rs_w"], level["rs_b"], pad=1)
    x = conv1d(apply_conv_block(p["final"], x), p["final_w"], p["final_b"], pad=0)
    return jnp.transpose(x, (0, 2, 1))


# The small ViTacT and one JIF step, as ours: a shared CNN (16-32-64-128, a residual block a
# stage, GroupNorm) per view, tactile tokens from two 1D convolutions, a 2-layer transformer
# decoder with 2 learned queries, then the inverse and forward dynamics MLPs, an EMA teacher with
# stop-gradient, the DynaMo loss plus beta * KL, AdamW on the student and the teacher update.
def linear(i, o):
    return {"w": normal(i, o, std=i**-0.5), "b": jnp.zeros(o)}


def apply_linear(p, x):
    return x @ p["w"] + p["b"]


def layer_norm(x, p, eps=1e-5):
    mean = x.mean(-1, keepdims=True)
    var = ((x - mean) ** 2).mean(-1, keepdims=True)
    return (x - mean) / jnp.sqrt(var + eps) * p["g"] + p["b"]


def norm_params(c):
    return {"g": jnp.ones(c), "b": jnp.zeros(c)}


def conv_w(o, i, k):
    return normal(o, i, k, k, std=(2.0 / (i * k * k)) ** 0.5)


# The small ViTacT's CNN: 16-32-64-128 channels, stage strides 2-2-1, 32-keypoint spatial softmax.
CNN_CHANNELS = [16, 32, 64, 128]
CNN_STRIDES = [2, 2, 1]
KEYPOINTS = 32


def vitact_params(token=64, queries=2, layers=2, latent=64, sources=5):
    chans = CNN_CHANNELS
    cnn = {"stem": conv_w(chans[0], 3, 3), "stem_norm": norm_params(chans[0]), "blocks": []}
    for i, o, s in zip(chans, chans[1:], CNN_STRIDES):
        block = {"conv1": conv_w(o, i, 3), "norm1": norm_params(o), "conv2": conv_w(o, o, 3), "norm2": norm_params(o)}
        if s != 1 or i != o:
            block["skip"] = conv_w(o, i, 1)
        cnn["blocks"].append(block)
    cnn["keypoints"] = conv_w(KEYPOINTS, chans[-1], 1)
    cnn["proj"] = linear(2 * KEYPOINTS, token)
    attn = lambda: {"q": linear(token, token), "k": {"w": normal(token, token, std=token**-0.5)}, "v": linear(token, token), "out": linear(token, token)}
    return {
        "cnn": cnn,
        "tactile": {"w1": normal(16, 1, 3, std=(2 / 3) ** 0.5), "b1": jnp.zeros(16), "w2": normal(32, 16, 3, std=(2 / 48) ** 0.5), "b2": jnp.zeros(32), "proj": linear(32, token)},
        "source": normal(sources, token, std=0.02),
        "queries": normal(queries, token, std=0.02),
        "layers": [
            {"n_self": norm_params(token), "self": attn(), "n_cross": norm_params(token), "n_ctx": norm_params(token), "cross": attn(),
             "n_mlp": norm_params(token), "fc1": linear(token, 4 * token), "fc2": linear(4 * token, token)}
            for _ in range(layers)
        ],
        "norm": norm_params(token),
        "out": linear(queries * token, latent),
    }


def gn(x, p):
    return group_norm(x, p["g"], p["b"], groups_for(x.shape[1]))


def spatial_softmax(maps):
    b, c, h, w = maps.shape
    weights = jax.nn.softmax(maps.reshape(b, c, h * w), axis=-1)
    xs, ys = jnp.meshgrid(jnp.linspace(-1.0, 1.0, w), jnp.linspace(-1.0, 1.0, h))
    position = jnp.stack([xs.reshape(-1), ys.reshape(-1)], -1)
    return (weights @ position).reshape(b, 2 * c)


def apply_cnn(p, x):
    x = jax.nn.relu(gn(conv2d((x - 0.5) * 2.0, p["stem"], 2, 1), p["stem_norm"]))
    for b, s in zip(p["blocks"], CNN_STRIDES):
        h = jax.nn.relu(gn(conv2d(x, b["conv1"], s, 1), b["norm1"]))
        h = gn(conv2d(h, b["conv2"], 1, 1), b["norm2"])
        x = jax.nn.relu(h + (conv2d(x, b["skip"], s, 0) if "skip" in b else x))
    return apply_linear(p["proj"], spatial_softmax(conv2d(x, p["keypoints"], 1, 0)))


def attention(p, q, kv, heads=4):
    b, nq, d = q.shape
    split = lambda x: x.reshape(b, x.shape[1], heads, d // heads).transpose(0, 2, 1, 3)
    qh, kh, vh = split(apply_linear(p["q"], q)), split(kv @ p["k"]["w"]), split(apply_linear(p["v"], kv))
    w = jax.nn.softmax(qh @ kh.transpose(0, 1, 3, 2) / jnp.sqrt(d // heads), -1)
    return apply_linear(p["out"], (w @ vh).transpose(0, 2, 1, 3).reshape(b, nq, d))


def vitact(p, images, tactile):
    b, views = images.shape[:2]
    tokens = apply_cnn(p["cnn"], images.reshape(b * views, *images.shape[2:])).reshape(b, views, -1)
    t = p["tactile"]
    x = tactile.reshape(b * tactile.shape[1], 1, -1)
    x = jax.nn.relu(conv1d(jax.nn.relu(conv1d(x, t["w1"], t["b1"])), t["w2"], t["b2"])).mean(-1)
    tokens = jnp.concatenate([tokens, apply_linear(t["proj"], x).reshape(b, tactile.shape[1], -1)], 1) + p["source"][None]
    q = jnp.broadcast_to(p["queries"][None], (b, *p["queries"].shape))
    for l in p["layers"]:
        n = layer_norm(q, l["n_self"])
        q = q + attention(l["self"], n, n)
        q = q + attention(l["cross"], layer_norm(q, l["n_cross"]), layer_norm(tokens, l["n_ctx"]))
        q = q + apply_linear(l["fc2"], jax.nn.gelu(apply_linear(l["fc1"], layer_norm(q, l["n_mlp"])), approximate=False))
    return apply_linear(p["out"], layer_norm(q, p["norm"]).reshape(b, -1))


def jif_loss(student, teacher, now, later, eps, z=8, beta=1e-3, lam=0.04):
    b = now[0].shape[0]
    x = vitact(student["encoder"], jnp.concatenate([now[0], later[0]]), jnp.concatenate([now[1], later[1]]))
    x_t, x_later = x[:b], x[b:]
    mlp = lambda p, h: apply_linear(p["fc2"], jax.nn.gelu(apply_linear(p["fc1"], h), approximate=False))
    stats = mlp(student["inverse"], jnp.concatenate([x_t, x_later], 1))
    mu, logvar = stats[:, :z], jnp.clip(stats[:, z:], -10, 10)
    pred = mlp(student["forward"], jnp.concatenate([x_t, mu + jnp.exp(0.5 * logvar) * eps], 1))
    target = jax.lax.stop_gradient(vitact(teacher, *later))
    cos = (pred * target).sum(-1) / (jnp.linalg.norm(pred, axis=-1) * jnp.linalg.norm(target, axis=-1) + 1e-8)
    centred = pred - pred.mean(0)
    cov = centred.T @ centred / (b - 1)
    cov_reg = ((cov**2).sum() - (jnp.diag(cov) ** 2).sum()) / pred.shape[1]
    kl = (0.5 * (jnp.exp(logvar) + mu**2 - 1 - logvar).sum(-1)).mean()
    return (1 - cos).mean() + lam * cov_reg + beta * kl


def bench_jif():
    encoder = vitact_params()
    student = {"encoder": encoder, "inverse": {"fc1": linear(128, 256), "fc2": linear(256, 16)}, "forward": {"fc1": linear(72, 256), "fc2": linear(256, 64)}}
    teacher = jax.tree.map(lambda x: x, encoder)
    state = adam_state(student)
    batch = lambda: (jnp.asarray(rng.uniform(0, 1, (16, 3, 3, 32, 32)), jnp.float32), normal(16, 2, 16))
    now, later = batch(), batch()

    @jax.jit
    def jif_step(student, teacher, state, key, rate):
        eps = jax.random.normal(key, (16, 8))
        grads = jax.grad(jif_loss)(student, teacher, now, later, eps)
        student, state = adamw(student, grads, state, 3e-4)
        teacher = jax.tree.map(lambda t, s: rate * t + (1 - rate) * s, teacher, student["encoder"])
        return student, teacher, state

    holder = [student, teacher, state, jax.random.PRNGKey(1), 0]

    def run_jif():
        holder[3], key = jax.random.split(holder[3])
        holder[4] += 1
        rate = 1.0 - 0.01 * (jnp.cos(jnp.pi * min(holder[4] / 1000, 1.0)) + 1) / 2
        holder[0], holder[1], holder[2] = jif_step(holder[0], holder[1], holder[2], key, rate)
        return holder[1]["out"]["b"]

    measure("jif_step", run_jif, 1, 5)
    print(f"# jif parameters {sum(x.size for x in jax.tree.leaves(student))}")


def main():
    print(f"# jax {jax.__version__} on {jax.devices()[0].platform}")
    p = cnn_params()
    state = adam_state(p)
    x, y = normal(64, 3, 64, 64), normal(64, 10)

    @jax.jit
    def cnn_step(p, state, x, y):
        grads = jax.grad(cnn_loss)(p, x, y)
        return adamw(p, grads, state, 1e-3)

    holder = [p, state]

    def run_cnn():
        holder[0], holder[1] = cnn_step(holder[0], holder[1], x, y)
        return holder[0]["head_b"]

    measure("cnn_step", run_cnn, 2, 7)

    cond_dim = 2 * 69 + 2
    up = unet_params(5, cond_dim)
    ustate = adam_state(up)
    alphas = jnp.cos((jnp.arange(101) / 100 + 0.008) / 1.008 * jnp.pi / 2) ** 2
    alphas_cumprod = alphas[1:] / alphas[0]
    obs, actions = normal(64, cond_dim), jnp.asarray(rng.uniform(-1, 1, (64, 16, 5)), jnp.float32)

    def policy_loss(p, key):
        k1, k2 = jax.random.split(key)
        t = jax.random.randint(k1, (64,), 0, 100)
        noise = jax.random.normal(k2, actions.shape)
        a = alphas_cumprod[t][:, None, None]
        noisy = jnp.sqrt(a) * actions + jnp.sqrt(1 - a) * noise
        return ((unet(p, noisy, t.astype(jnp.float32), obs) - noise) ** 2).mean()

    @jax.jit
    def policy_step(p, state, key):
        grads = jax.grad(policy_loss)(p, key)
        return adamw(p, grads, state, 1e-4)

    uholder = [up, ustate, jax.random.PRNGKey(0)]
    # XLA's count of the step's floating-point operations, for GFLOP/s against the CPU's peak.
    cost = policy_step.lower(up, ustate, jax.random.PRNGKey(0)).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    print(f"# policy_step flops {int(cost.get('flops', 0))}", flush=True)

    def run_policy():
        uholder[2], key = jax.random.split(uholder[2])
        uholder[0], uholder[1] = policy_step(uholder[0], uholder[1], key)
        return uholder[0]["final_b"]

    measure("policy_step", run_policy, 2, 9)

    timesteps = list(range(90, -1, -10))

    @jax.jit
    def ddim(p, x, cond):
        for i, t in enumerate(timesteps):
            eps = unet(p, x, jnp.full((1,), float(t)), cond)
            a_t = alphas_cumprod[t]
            a_prev = alphas_cumprod[timesteps[i + 1]] if i + 1 < len(timesteps) else 1.0
            x0 = jnp.clip((x - jnp.sqrt(1 - a_t) * eps) / jnp.sqrt(a_t), -1, 1)
            x = jnp.sqrt(a_prev) * x0 + jnp.sqrt(1 - a_prev) * eps
        return x

    noise, cond = normal(1, 8, 5), obs[:1]
    measure("ddim10_chunk", lambda: ddim(uholder[0], noise, cond), 3, 21)
    bench_jif()
    if SERVE:
        serve()


if __name__ == "__main__":
    main()
