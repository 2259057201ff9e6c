"""PyTorch port of the `small` ChiTransformer (`chi_model::presets::small()`) and its
training step as in `examples/step_time.rs`: forward of both views, loss
`mean(master depth) + mean(reference depth) + L_o + L_Lambda` (paper regularisers),
backward, optionally Adam (`embed.*` at lr 1e-5, the rest at 1e-4, no weight decay).

Each class mirrors the candle module named in its docstring, and every parameter has the
name of candle's VarBuilder path, so `load_state_dict(strict=True)` takes candle's
`model.safetensors` as it is.

    # equivalence: candle dumps weights, inputs, outputs, loss and gradients, PyTorch compares
    cargo run --release -p chi-model --example step_time -- small 2 256 256 1 --dump /tmp/chi-dump
    python crates/chi-model/benches/small_step.py --check /tmp/chi-dump [--f64]
    # timing, the same work as `step_time small 4 256 256 N` (one thread)
    RAYON_NUM_THREADS=1 python crates/chi-model/benches/small_step.py --time 4 256 256 6 [--adam]

RAYON_NUM_THREADS (default 1) sets torch.set_num_threads, as it sets candle's.
`--sdpa` uses `F.scaled_dot_product_attention` in the SA layers instead of the explicit
`softmax(q k^T / sqrt(d)) v` (chi's packed attention, `chi_nn::attention`, computes the latter).
"""
import argparse
import json
import math
import os
import time

import torch
import torch.nn.functional as F
from torch import nn

# `serde_json` of `presets::small()` (checked against the dump's config.json in --check)
SMALL = {
    "embed": {"kind": "stem", "widths": [16, 32, 64, 128]},
    "dim": 128, "heads": 4, "mlp_ratio": 2, "layer_norm_eps": 1e-6, "l_sa": 2, "l_dcr": 2,
    "towers": "separate", "readd_pos_embed": False, "image_size": [256, 256],
    "polarized": {"variant": "spectral", "modes": 2, "combine": "project", "u_init": "orthogonal"},
    "gpca": {"mode": "rectilinear", "score": "quadratic", "learn_constant": False,
             "gate_init": 1.0, "tau_init": 1.0},
    "heat": {"form": {"kind": "sigmoid", "offset_init": 0.5, "temperature_init": 0.1}, "eps": 1e-8},
    "decoder": {"features": 16,
                "taps": [{"kind": "level", "level": 5, "stride": 32},
                         {"kind": "level", "level": 3, "stride": 16},
                         {"kind": "embed", "index": 1}],
                "head_channels": 8, "align_corners": False},
    "min_depth": 0.1, "max_depth": 100.0, "stereo": True,
}
SDPA = False
NORM_EPS = 1e-12  # regularizers.rs: under the square root of the Frobenius norm


def uniform(shape, bound):
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


def const(shape, value):
    return nn.Parameter(torch.full(shape, float(value)))


# ------------------------------------------------------------------ chi_nn::resize, chi_nn::conv

def upsample2x(x):
    """chi_nn::resize::upsample2x with align_corners = false (half-pixel x2 stencil)."""
    return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)


class Conv(nn.Module):
    """conv::Conv: kernel (O, C, k, k), padding k // 2, PyTorch's fan-in uniform init."""

    def __init__(self, c_in, c_out, k, stride=1, bias=True, bias_value=None):
        super().__init__()
        bound = 1 / math.sqrt(c_in * k * k)
        self.weight = uniform((c_out, c_in, k, k), bound)
        if bias_value is not None:
            self.bias = const((c_out,), bias_value)
        else:
            self.bias = uniform((c_out,), bound) if bias else None
        self.stride, self.padding = stride, k // 2

    def forward(self, x):
        return F.conv2d(x, self.weight, self.bias, self.stride, self.padding)


def norm_groups(channels, max_groups):
    """embed::norm_groups."""
    g = max_groups
    while g > 1 and channels % g != 0:
        g //= 2
    return g


# ------------------------------------------------------------------ embed/, tokens.rs

class StemStage(nn.Module):
    """embed::stem::StemStage: stride-2 3x3 conv (no bias), GroupNorm, ReLU."""

    def __init__(self, c_in, c):
        super().__init__()
        self.conv = Conv(c_in, c, 3, 2, bias=False)
        self.norm = nn.GroupNorm(norm_groups(c, 8), c, eps=1e-5)

    def forward(self, x):
        return F.relu(self.norm(self.conv(x)))


class PatchEmbed(nn.Module):
    """embed::PatchEmbed with the light stem (`embed.stem.{k}`, `embed.proj`)."""

    def __init__(self, widths, dim):
        super().__init__()
        self.stem = nn.ModuleList(StemStage(c_in, c) for c_in, c in zip([3] + widths[:-1], widths))
        self.proj = Conv(widths[-1], dim, 1)

    def forward(self, x):
        outs = []
        for stage in self.stem:
            x = stage(x)
            outs.append(x)
        feat = self.proj(x)
        grid = feat.shape[2:]
        return feat.flatten(2).transpose(1, 2), [outs[1], outs[2]], tuple(grid)


class Tokens(nn.Module):
    """tokens::Tokens: `cls` (1, 1, D), `pos_embed` (1, 1 + N, D) on the training grid."""

    def __init__(self, dim, grid):
        super().__init__()
        self.cls = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.pos_embed = nn.Parameter(torch.randn(1, 1 + grid[0] * grid[1], dim) * 0.02)
        self.grid = tuple(grid)

    def pos(self, grid):
        """Tokens::pos_embed: the patch part resized bilinearly (half-pixel) to `grid`."""
        if grid == self.grid:
            return self.pos_embed
        d = self.pos_embed.shape[2]
        img = self.pos_embed[0, 1:].t().reshape(1, d, *self.grid)
        patch = F.interpolate(img, size=grid, mode="bilinear", align_corners=False)
        return torch.cat([self.pos_embed[:, :1], patch.reshape(d, -1).t().unsqueeze(0)], 1)

    def forward(self, patches, grid):
        b, _, d = patches.shape
        return torch.cat([self.cls.expand(b, 1, d), patches], 1) + self.pos(grid)


# ------------------------------------------------------------------ chi_model::vit_layer

class Mlp(nn.Module):
    """attention::Mlp: fc2(gelu(fc1(x))), exact GELU."""

    def __init__(self, c_in, hidden, c_out):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(c_in, hidden), nn.Linear(hidden, c_out)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class SelfAttention(nn.Module):
    """vit_layer::SelfAttention: fused qkv, softmax(q k^T / sqrt(hd)) v, proj."""

    def __init__(self, dim, heads):
        super().__init__()
        self.qkv, self.proj, self.heads = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim), heads

    def forward(self, x):
        b, n, d = x.shape
        hd = d // self.heads
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, hd).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        if SDPA:
            out = F.scaled_dot_product_attention(q, k, v)
        else:
            out = torch.softmax(q @ k.transpose(-2, -1) * (1 / math.sqrt(hd)), -1) @ v
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class SaBlock(nn.Module):
    """vit_layer::SaBlock: pre-norm ViT layer."""

    def __init__(self, cfg):
        super().__init__()
        d, eps = cfg["dim"], cfg["layer_norm_eps"]
        self.norm1, self.norm2 = nn.LayerNorm(d, eps=eps), nn.LayerNorm(d, eps=eps)
        self.attn = SelfAttention(d, cfg["heads"])
        self.mlp = Mlp(d, cfg["mlp_ratio"] * d, d)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class Tower(nn.Module):
    """`master.sa.{i}` / `reference.sa.{i}` (separate towers)."""

    def __init__(self, cfg):
        super().__init__()
        self.sa = nn.ModuleList(SaBlock(cfg) for _ in range(cfg["l_sa"]))


# ------------------------------------------------------------------ polarized.rs, gpca.rs, heat.rs

class PolarizedAttention(nn.Module):
    """polarized::PolarizedAttention, spectral form, modes combined by `w`."""

    def __init__(self, dim, modes):
        super().__init__()
        self.u = nn.Parameter(torch.nn.init.orthogonal_(torch.empty(dim, dim)))
        self.register_parameter("lambda", nn.Parameter(torch.empty(modes, dim).uniform_(0.9, 1.1)))
        self.w = nn.Linear(modes * dim, dim, bias=False)
        self.dim, self.modes = dim, modes

    def lambdas(self):
        return getattr(self, "lambda").abs()

    def content_scores(self, q, k):
        beta = 1 / math.sqrt(self.dim)
        ut = self.u.t()
        qu, ku = q @ ut, k @ ut
        lam = self.lambdas().reshape(1, self.modes, 1, self.dim)
        q_modes = qu.unsqueeze(1) * lam
        return (q_modes @ ku.unsqueeze(1).transpose(2, 3)) * beta

    def retrieve(self, attn, values):
        b, s, nq, _ = attn.shape
        outs = attn @ values.unsqueeze(1)
        return self.w(outs.permute(0, 2, 1, 3).reshape(b, nq, s * self.dim))


def relative_basis(grid, dev):
    """gpca::relative_basis: (6, N, N) of (1, dx, dy, dx dy, dx^2, dy^2), key minus query."""
    gh, gw = grid
    idx = torch.arange(gh * gw, device=dev)
    y, x = (idx // gw).float(), (idx % gw).float()
    dx, dy = x[None, :] - x[:, None], y[None, :] - y[:, None]
    return torch.stack([torch.ones_like(dx), dx, dy, dx * dy, dx * dx, dy * dy])


class Gpca(nn.Module):
    """gpca::Gpca, rectilinear mode, quadratic score: `gate`, `tau`."""

    def __init__(self, cfg):
        super().__init__()
        self.gate = const((1,), cfg["gate_init"])
        self.tau = const((1,), cfg["tau_init"])

    def positional_scores(self, grid, dev):
        n = grid[0] * grid[1]
        v = torch.tensor([0.0, 0, 0, 0, 0, 1], device=dev).unsqueeze(0).repeat(n, 1)
        q = (v.t().reshape(6, n, 1) * relative_basis(grid, dev)).sum(0)
        return q * -self.tau.abs()

    def combine(self, content, positional):
        gate = torch.sigmoid(self.gate)
        return content * (1 - gate) + positional.unsqueeze(1) * gate


class Heat(nn.Module):
    """heat::Heat, sigmoid form: `offset`, `temperature`."""

    def __init__(self, cfg):
        super().__init__()
        form = cfg["form"]
        self.offset = const((1,), form["offset_init"])
        self.temperature = const((1,), form["temperature_init"])
        self.eps = cfg["eps"]

    def entropy(self, attn):
        return -(attn * torch.log(attn + self.eps)).sum(-1)

    def heat(self, h, n_keys):
        t = self.temperature.abs() + 1e-4
        z = (h / math.log(max(n_keys, 2)) - self.offset) / t
        return 1 - torch.sigmoid(z)


# ------------------------------------------------------------------ dcr_block.rs

def argmin_onehot(x):
    """chi_nn::reduce::argmin_onehot: constant one-hot of the smallest entry along dim 1."""
    best = x.detach().argmin(1, keepdim=True)
    modes = torch.arange(x.shape[1], device=x.device).reshape(1, -1, 1)
    return (modes == best).to(x.dtype)


class CrossAttention(nn.Module):
    """dcr_block::CrossAttention: polarized GPCA + Heat blending."""

    def __init__(self, cfg):
        super().__init__()
        d, eps = cfg["dim"], cfg["layer_norm_eps"]
        self.norm_q, self.norm_k = nn.LayerNorm(d, eps=eps), nn.LayerNorm(d, eps=eps)
        self.polar = PolarizedAttention(d, cfg["polarized"]["modes"])
        self.gpca = Gpca(cfg["gpca"])
        self.heat = Heat(cfg["heat"])
        self.blend = Mlp(2 * d, cfg["mlp_ratio"] * d, d)

    def forward(self, master, reference, grid):
        b, n1, _ = master.shape
        n = n1 - 1
        m_patch, r_cls, r_patch = master[:, 1:], reference[:, :1], reference[:, 1:]
        q, k = self.norm_q(m_patch), self.norm_k(r_patch)
        content = torch.softmax(self.polar.content_scores(q, k), -1)
        pos = self.gpca.positional_scores(grid, master.device).reshape(1, 1, n, n)
        positional = torch.softmax(pos, -1).squeeze(1)
        combined = self.gpca.combine(content, positional)
        entropy = self.heat.entropy(combined)
        lowest = (entropy * argmin_onehot(entropy)).sum(1)
        heat = self.heat.heat(lowest, n)
        retrieved = torch.cat([r_cls, self.polar.retrieve(combined, r_patch)], 1)
        heat_all = torch.cat([torch.ones(b, 1, dtype=heat.dtype), heat], 1).unsqueeze(2)
        update = self.blend(torch.cat([master, retrieved], 2))
        return master + update * heat_all, heat


class DcrBlock(nn.Module):
    """dcr_block::DcrBlock (`dcr.{j}.ca`, `.master_sa`, `.reference_sa`)."""

    def __init__(self, cfg):
        super().__init__()
        self.ca = CrossAttention(cfg)
        self.master_sa, self.reference_sa = SaBlock(cfg), SaBlock(cfg)


# ------------------------------------------------------------------ decoder/

class Reassemble(nn.Module):
    """decoder::reassemble::Reassemble: tokens (readout, proj, resample) or a feature map (conv)."""

    def __init__(self, cfg, tap):
        super().__init__()
        f, d, p = cfg["decoder"]["features"], cfg["dim"], 1 << len(cfg["embed"]["widths"])
        self.tokens = tap["kind"] == "level"
        if self.tokens:
            self.readout = nn.Linear(2 * d, d)
            self.proj = Conv(d, f, 1)
            assert tap["stride"] >= p, "transposed-conv upsampling is not ported"
            s = tap["stride"] // p
            self.resample = Conv(f, f, 3, s) if s > 1 else None
        else:
            self.conv = Conv(cfg["embed"]["widths"][tap["index"] + 1], f, 3, bias=False)

    def forward(self, x, grid):
        if not self.tokens:
            return self.conv(x)
        b, n1, d = x.shape
        patches, cls = x[:, 1:], x[:, :1].expand(b, n1 - 1, d)
        t = F.gelu(self.readout(torch.cat([patches, cls], 2)))
        img = self.proj(t.transpose(1, 2).reshape(b, d, grid[0], grid[1]))
        return img if self.resample is None else self.resample(img)


class ResidualConvUnit(nn.Module):
    """decoder::fusion::ResidualConvUnit."""

    def __init__(self, f):
        super().__init__()
        self.conv1, self.conv2 = Conv(f, f, 3), Conv(f, f, 3)

    def forward(self, x):
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """decoder::fusion::FusionBlock (`rcu1` absent in the coarsest)."""

    def __init__(self, f, has_prev, upsample):
        super().__init__()
        self.rcu1 = ResidualConvUnit(f) if has_prev else None
        self.rcu2 = ResidualConvUnit(f)
        self.out_conv = Conv(f, f, 1)
        self.upsample = upsample

    def forward(self, skip, prev):
        x = skip if prev is None else prev + self.rcu1(skip)
        x = self.rcu2(x)
        return self.out_conv(upsample2x(x) if self.upsample else x)


class DepthHead(nn.Module):
    """decoder::head::DepthHead: conv, x2, conv, ReLU, 1x1 conv, sigmoid -> depth."""

    def __init__(self, cfg):
        super().__init__()
        dc = cfg["decoder"]
        f, half, c = dc["features"], max(dc["features"] // 2, 1), dc["head_channels"]
        lo, hi = 1 / cfg["max_depth"], 1 / cfg["min_depth"]
        s = (1 / math.sqrt(cfg["min_depth"] * cfg["max_depth"]) - lo) / (hi - lo)
        self.conv1, self.conv2 = Conv(f, half, 3), Conv(half, c, 3)
        self.conv3 = Conv(c, 1, 1, bias_value=math.log(s / (1 - s)))
        self.min_disp, self.max_disp = lo, hi

    def forward(self, x):
        h = F.relu(self.conv2(upsample2x(self.conv1(x))))
        s = torch.sigmoid(self.conv3(h))
        return 1 / (s * (self.max_disp - self.min_disp) + self.min_disp)

    def upsample_depth(self, depth):
        return 1 / upsample2x(1 / depth)


def tap_stride(tap):
    return 4 << tap["index"] if tap["kind"] == "embed" else tap["stride"]


class Decoder(nn.Module):
    """decoder::Decoder: reassemble and fuse the taps coarse to fine, head, x2 depth steps."""

    def __init__(self, cfg):
        super().__init__()
        taps, f = cfg["decoder"]["taps"], cfg["decoder"]["features"]
        self.taps = taps
        self.reassemble = nn.ModuleList(Reassemble(cfg, t) for t in taps)
        up = [k + 1 == len(taps) or tap_stride(taps[k + 1]) < tap_stride(t) for k, t in enumerate(taps)]
        self.fusion = nn.ModuleList(FusionBlock(f, k > 0, up[k]) for k in range(len(taps)))
        self.head = DepthHead(cfg)

    def forward(self, levels, embed_taps, grid):
        path = None
        for tap, re, fu in zip(self.taps, self.reassemble, self.fusion):
            x = embed_taps[tap["index"]] if tap["kind"] == "embed" else levels[tap["level"]]
            path = fu(re(x, grid), path)
        depth = self.head(path)
        for _ in range(int(math.log2(tap_stride(self.taps[-1]) // 4))):
            depth = self.head.upsample_depth(depth)
        return depth


# ------------------------------------------------------------------ model.rs, regularizers.rs

class ChiTransformer(nn.Module):
    """model::ChiTransformer with separate towers, training forward (both views)."""

    def __init__(self, cfg):
        super().__init__()
        assert cfg["towers"] == "separate" and cfg["stereo"] and not cfg["readd_pos_embed"]
        assert cfg["embed"]["kind"] == "stem" and len(cfg["embed"]["widths"]) == 4
        assert cfg["polarized"]["variant"] == "spectral" and cfg["polarized"]["combine"] == "project"
        g = cfg["gpca"]
        assert g["mode"] == "rectilinear" and g["score"] == "quadratic"
        assert cfg["heat"]["form"]["kind"] == "sigmoid" and not cfg["decoder"]["align_corners"]
        self.cfg = cfg
        p = 1 << len(cfg["embed"]["widths"])
        self.embed = PatchEmbed(cfg["embed"]["widths"], cfg["dim"])
        self.tokens = Tokens(cfg["dim"], [s // p for s in cfg["image_size"]])
        self.master, self.reference = Tower(cfg), Tower(cfg)
        self.dcr = nn.ModuleList(DcrBlock(cfg) for _ in range(cfg["l_dcr"]))
        self.decoder = Decoder(cfg)
        self.tapped = {t["level"] for t in cfg["decoder"]["taps"] if t["kind"] == "level"}

    def forward(self, master, reference):
        b = master.shape[0]
        x = torch.cat([master, reference], 0) * 2 - 1
        patches, taps, grid = self.embed(x)
        toks = self.tokens(patches, grid)
        m, r = toks[:b], toks[b:]
        levels = {}

        def record(level):
            if level in self.tapped:
                levels[level] = torch.cat([m, r], 0)

        for i, (ms, rs) in enumerate(zip(self.master.sa, self.reference.sa)):
            m, r = ms(m), rs(r)
            record(i)
        heat = None
        for j, block in enumerate(self.dcr):
            m, heat = block.ca(m, r, grid)
            level = self.cfg["l_sa"] + 2 * j
            record(level)
            m, r = block.master_sa(m), block.reference_sa(r)
            record(level + 1)
        depth = self.decoder(levels, taps, grid)
        return depth[:b], depth[b:], heat.reshape(b, 1, grid[0], grid[1])


def frobenius(x):
    return (x.square().sum() + NORM_EPS).sqrt()


def regularization(model):
    """regularizers::regularization, paper form: sums of L_o(U) and L_Lambda over the blocks."""
    ortho = lam = torch.zeros((), dtype=model.dcr[0].ca.polar.u.dtype)
    for block in model.dcr:
        polar = block.ca.polar
        u = polar.u
        d = u.shape[0]
        ortho = ortho + frobenius(u.t() @ u - torch.eye(d, dtype=u.dtype)) / (d * d)
        a = polar.lambdas().abs()
        prod, norms = a[0], frobenius(a[0])
        for i in range(1, a.shape[0]):
            prod, norms = prod * a[i], norms * frobenius(a[i])
        lam = lam + (prod - 1).abs().sum() / norms
    return ortho, lam


def training_loss(model, master, reference):
    md, rd, heat = model(master, reference)
    ortho, lam = regularization(model)
    loss = md.mean() + rd.mean() + ortho + lam
    return loss, {"master_depth": md, "reference_depth": rd, "last_heat": heat,
                  "loss": loss, "orthogonality": ortho, "lambda": lam}


# ------------------------------------------------------------------ check and time

def rel(ours, ref):
    """max|ours - ref| / max|ref|, and the max abs difference."""
    a, b = ours.detach().double(), ref.detach().double()
    diff = (a - b).abs().max().item()
    return diff / (b.abs().max().item() + 1e-30), diff


def run_check_step(path, cfg, io, dtype):
    """Outputs and gradients of the training step on the dump's weights and inputs."""
    from safetensors.torch import load_file

    model = ChiTransformer(cfg)
    model.load_state_dict(load_file(os.path.join(path, "model.safetensors")), strict=True)
    model = model.to(dtype)
    loss, out = training_loss(model, io["master"].to(dtype), io["reference"].to(dtype))
    loss.backward()
    return out, {n: p.grad for n, p in model.named_parameters()}


def check(path, f64):
    """Compares candle's dump with this port in float32 (and float64 with `f64`)."""
    from safetensors.torch import load_file

    with open(os.path.join(path, "config.json")) as fh:
        cfg = json.load(fh)
    assert cfg == SMALL, f"config.json is not presets::small():\n{cfg}"
    io = load_file(os.path.join(path, "io.safetensors"))
    grads = load_file(os.path.join(path, "grads.safetensors"))
    out32, g32 = run_check_step(path, cfg, io, torch.float32)
    missing = sorted(set(g32) ^ set(grads))
    assert not missing, f"variables without a gradient on one side: {missing}"
    out64, g64 = run_check_step(path, cfg, io, torch.float64) if f64 else ({}, {})
    print(f"torch {torch.__version__}, {sum(g.numel() for g in g32.values())} parameters in "
          f"{len(g32)} variables, inputs {tuple(io['master'].shape)}")
    print("rel = max|a - b| / max|b|; c = candle f32, t = torch f32, T = torch f64")
    cols = ["abs c-t", "rel c-t"] + (["rel c-T", "rel t-T"] if f64 else [])
    header = f"{'tensor':34}" + "".join(f"{c:>10}" for c in cols) + f"{'max|c|':>10}"

    def row(name, c, t, t64):
        r, d = rel(t, c)
        vals = [d, r] + ([rel(c, t64)[0], rel(t, t64)[0]] if f64 else [])
        return r, f"{name:34}" + "".join(f"{v:10.2e}" for v in vals) + f"{c.abs().max().item():10.2e}"

    print(header)
    for k in out32:
        print(row(k, io[k], out32[k], out64.get(k))[1])
    rows = sorted((row(k, grads[k], g32[k], g64.get(k)) for k in grads), key=lambda r: -r[0])
    print(f"\ngradients, worst 12 of {len(rows)} by rel c-t:")
    print(header)
    for r in rows[:12]:
        print(r[1])
    rels = sorted(r[0] for r in rows)
    print(f"gradient rel c-t: median {rels[len(rels) // 2]:.2e}, 90th percentile "
          f"{rels[int(0.9 * (len(rels) - 1))]:.2e}, max {rels[-1]:.2e}")


def time_steps(batch, h, w, steps, use_adam):
    threads = torch.get_num_threads()
    model = ChiTransformer(SMALL)
    opt = None
    if use_adam:
        embed = [p for n, p in model.named_parameters() if n.startswith("embed.")]
        rest = [p for n, p in model.named_parameters() if not n.startswith("embed.")]
        opt = torch.optim.Adam([{"params": embed, "lr": 1e-5}, {"params": rest, "lr": 1e-4}])
    a, b = torch.rand(batch, 3, h, w), torch.rand(batch, 3, h, w)
    print(f"torch {torch.__version__}, {threads} thread(s), sdpa {SDPA}, batch {batch}, {h}x{w}")
    times = []  # per step: forward, backward, Adam, total seconds
    for step in range(steps):
        for p in model.parameters():
            p.grad = None  # candle builds a fresh gradient store every step
        t0 = time.perf_counter()
        loss, _ = training_loss(model, a, b)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        if opt is not None:
            opt.step()
        t3 = time.perf_counter()
        times.append((t1 - t0, t2 - t1, t3 - t2, t3 - t0))
        print(f"step {step}: {format_times(times[-1], opt is not None)}")
    if len(times) > 1:
        med = [sorted(t[i] for t in times[1:])[(len(times) - 1) // 2] for i in range(4)]
        print(f"median of steps 1-{len(times) - 1}: {format_times(med, opt is not None)}")


def format_times(t, adam):
    """The line format of step_time.rs."""
    a = f", adam {t[2]:.3f} s" if adam else ""
    return f"forward {t[0]:.3f} s, backward {t[1]:.3f} s{a}, total {t[3]:.3f} s"


def main():
    global SDPA
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", metavar="DIR", help="compare against a step_time --dump DIR")
    ap.add_argument("--f64", action="store_true", help="run the check in float64")
    ap.add_argument("--time", nargs=4, type=int, metavar=("BATCH", "H", "W", "STEPS"))
    ap.add_argument("--adam", action="store_true", help="time an Adam update too")
    ap.add_argument("--sdpa", action="store_true", help="F.scaled_dot_product_attention")
    args = ap.parse_args()
    SDPA = args.sdpa
    torch.set_num_threads(int(os.environ.get("RAYON_NUM_THREADS", 1)))
    torch.set_num_interop_threads(1)
    if args.check:
        check(args.check, args.f64)
    if args.time:
        time_steps(*args.time, args.adam)
    if not (args.check or args.time):
        ap.print_help()


if __name__ == "__main__":
    main()
