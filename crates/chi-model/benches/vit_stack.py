"""PyTorch side of `benches/vit_stack.rs`: the same 8 pre-norm ViT blocks (width 192,
3 heads, GELU MLP ratio 4, 257 tokens, batch 4, LayerNorm eps 1e-6), forward and
forward + backward + Adam step (loss mean(y^2)), and the same op kinds, each forward +
backward. Median of REPS (default 7) timed runs after one warm-up.

    RAYON_NUM_THREADS=1 python crates/chi-model/benches/vit_stack.py

RAYON_NUM_THREADS (default: all cores) sets torch.set_num_threads, as it sets candle's.
"""
import os
import time

import torch
from torch import nn

THREADS = int(os.environ.get("RAYON_NUM_THREADS", os.cpu_count()))
REPS = int(os.environ.get("REPS", 7))
torch.set_num_threads(THREADS)
torch.set_num_interop_threads(1)


def median(f):
    f()
    times = []
    for _ in range(REPS):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return sorted(times)[REPS // 2]


class Block(nn.Module):
    def __init__(self, d=192, heads=3, ratio=4):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(d, eps=1e-6)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d, eps=1e-6)
        self.fc1 = nn.Linear(d, ratio * d)
        self.fc2 = nn.Linear(ratio * d, d)

    def forward(self, x):
        b, n, d = x.shape
        hd = d // self.heads
        qkv = self.qkv(self.norm1(x)).reshape(b, n, 3, self.heads, hd).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        att = torch.softmax(q @ k.transpose(-2, -1) * hd**-0.5, dim=-1)
        x = x + self.proj((att @ v).transpose(1, 2).reshape(b, n, d))
        return x + self.fc2(nn.functional.gelu(self.fc1(self.norm2(x))))


def op_time(shape, f):
    x = torch.randn(*shape, requires_grad=True)
    w = torch.randn_like(f(x))
    return median(lambda: (f(x) * w).sum().backward())


def main():
    model = nn.Sequential(*[Block() for _ in range(8)])
    x = torch.randn(4, 257, 192)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    print(f"torch {torch.__version__} {THREADS} thread(s), median of {REPS}")
    with torch.no_grad():
        fwd = median(lambda: model(x))
    print(f"vit8 forward                      {fwd:.4f} s")

    def step():
        opt.zero_grad()
        model(x).pow(2).mean().backward()
        opt.step()

    print(f"vit8 forward+backward+adam        {median(step):.4f} s")
    sm = op_time((12, 257, 257), lambda t: torch.softmax(t, -1))
    print(f"softmax 12x257x257 f+b            {sm:.5f} s")
    ln = nn.LayerNorm(192, eps=1e-6)
    print(f"layer norm 4x257x192 f+b          {op_time((4, 257, 192), ln):.5f} s")
    print(f"gelu 4x257x768 f+b                {op_time((4, 257, 768), nn.functional.gelu):.5f} s")
    a = torch.randn(1024, 1024)
    mm = median(lambda: a @ a)
    print(f"matmul 1024^3 fwd                 {mm:.5f} s ({2 * 1024**3 / mm / 1e9:.1f} GFLOP/s)")
    q, kt = torch.randn(12, 257, 64), torch.randn(12, 64, 257)
    sc = median(lambda: q @ kt)
    print(f"scores 12x257x64@64x257 fwd       {sc:.5f} s ({2 * 12 * 257 * 257 * 64 / sc / 1e9:.1f} GFLOP/s)")
    lin = nn.Linear(192, 768)
    print(f"linear 192->768 on 4x257 f+b      {op_time((4, 257, 192), lin):.5f} s")


if __name__ == "__main__":
    main()
