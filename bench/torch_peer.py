"""PyTorch eager peer of the foresight policy benchmark (run by hand, see docs/benchmarks.md).

The same network as policy/src/model (context encoder, adaLN-Zero transformer action expert over
H chunk tokens, separate action and potential heads), the same batch (128) and the same loop
(decoupled AWR step with the one-step baseline, BC step, best-of-K Euler sampling at NFE 10).

    python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch numpy
    /tmp/torchvenv/bin/python bench/torch_peer.py --threads 1
    /tmp/torchvenv/bin/python bench/torch_peer.py --threads 1 --backbone residual_mlp

`--backbone residual_mlp` is the learner's default network instead (policy/src/model/mlp.rs):
the flattened chunk, the sigma embedding and the context into a linear layer, pre-norm residual
blocks z + W2 silu(W1 LN(z)), then LN, silu and a narrow per-step output (64 features per step)
for the same two heads; `FORESIGHT_BENCH_BACKBONE=residual_mlp` makes the burn bench's twin.
"""
import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

OBS, DA, H, D, DEPTH, HEADS, MLP, TASKS = 64, 10, 16, 64, 2, 4, 2, 5
MLP_RATIO = MLP


def sigma_embedding(sigma, dim):
    half = dim // 2
    freqs = torch.tensor([1000.0 ** (-i / half) * 1000.0 for i in range(half)])
    ang = sigma[:, None] * freqs[None, :]
    return torch.cat([ang.sin(), ang.cos()], 1)


class Block(nn.Module):
    def __init__(self):
        super().__init__()
        self.norm_attn = nn.LayerNorm(D, elementwise_affine=True, bias=False)
        self.qkv = nn.Linear(D, 3 * D)
        self.attn_out = nn.Linear(D, D)
        self.norm_mlp = nn.LayerNorm(D, elementwise_affine=True, bias=False)
        self.mlp_in = nn.Linear(D, MLP * D)
        self.mlp_out = nn.Linear(MLP * D, D)


def modulate(x, shift, scale):
    return x * (1 + scale[:, None]) + shift[:, None]


class VelocityField(nn.Module):
    def __init__(self):
        super().__init__()
        self.obs_in, self.obs_out = nn.Linear(OBS, D), nn.Linear(D, D)
        self.task = nn.Embedding(TASKS, D)
        self.token_in = nn.Linear(DA + 1, D)
        self.position = nn.Parameter(torch.randn(H, D) * 0.02)
        self.time_in, self.time_out = nn.Linear(D, D), nn.Linear(D, D)
        self.modulation = nn.Linear(D, (6 * DEPTH + 2) * D)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)
        self.blocks = nn.ModuleList([Block() for _ in range(DEPTH)])
        self.norm_out = nn.LayerNorm(D, bias=False)
        self.action_head, self.potential_head = nn.Linear(D, DA), nn.Linear(D, 1)

    def encode(self, obs, task):
        return self.obs_out(F.silu(self.obs_in(obs))) + self.task(task)

    def forward_encoded(self, x, sigma, cond):
        b = x.shape[0]
        t = self.time_out(F.silu(self.time_in(sigma_embedding(sigma, D))))
        mods = self.modulation(F.silu(t + cond)).chunk(6 * DEPTH + 2, 1)
        z = self.token_in(x) + self.position[None]
        for i, blk in enumerate(self.blocks):
            m = mods[6 * i: 6 * i + 6]
            y = modulate(blk.norm_attn(z), m[0], m[1])
            q, k, v = blk.qkv(y).reshape(b, H, 3, HEADS, D // HEADS).permute(2, 0, 3, 1, 4)
            ctx = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, H, D)
            z = z + blk.attn_out(ctx) * m[2][:, None]
            y = modulate(blk.norm_mlp(z), m[3], m[4])
            z = z + blk.mlp_out(F.gelu(blk.mlp_in(y))) * m[5][:, None]
        f = modulate(self.norm_out(z), mods[-2], mods[-1])
        return torch.cat([self.action_head(f), self.potential_head(f)], 2)


TOKEN = 64  # RESIDUAL_TOKEN_WIDTH: features per chunk step out of the residual trunk


class ResidualMlpField(nn.Module):
    """The residual MLP velocity field (policy/src/model/mlp.rs) with the same context encoder."""

    def __init__(self):
        super().__init__()
        self.obs_in, self.obs_out = nn.Linear(OBS, D), nn.Linear(D, D)
        self.task = nn.Embedding(TASKS, D)
        self.input = nn.Linear(H * (DA + 1) + 2 * D, D)
        self.norms = nn.ModuleList([nn.LayerNorm(D) for _ in range(DEPTH)])
        self.expand = nn.ModuleList([nn.Linear(D, MLP_RATIO * D) for _ in range(DEPTH)])
        self.project = nn.ModuleList([nn.Linear(MLP_RATIO * D, D) for _ in range(DEPTH)])
        self.norm_out = nn.LayerNorm(D)
        self.output = nn.Linear(D, H * TOKEN)
        self.action_head, self.potential_head = nn.Linear(TOKEN, DA), nn.Linear(TOKEN, 1)

    def encode(self, obs, task):
        return self.obs_out(F.silu(self.obs_in(obs))) + self.task(task)

    def forward_encoded(self, x, sigma, cond):
        b = x.shape[0]
        z = self.input(torch.cat([x.reshape(b, -1), sigma_embedding(sigma, D), cond], 1))
        for norm, expand, project in zip(self.norms, self.expand, self.project):
            z = z + project(F.silu(expand(norm(z))))
        f = F.silu(self.output(F.silu(self.norm_out(z)))).reshape(b, H, TOKEN)
        return torch.cat([self.action_head(f), self.potential_head(f)], 2)


def train_step(model, opt, batch, mode, baseline_nfe=1, tau=0.3, clip_m=20.0):
    obs, task, actions, y = batch
    b = obs.shape[0]
    x1 = torch.cat([actions, y[:, None, None].expand(b, H, 1)], 2)
    x0 = torch.randn_like(x1)
    sigma = torch.rand(b)
    w = None
    if mode == "decoupled":
        with torch.no_grad():
            cond = model.encode(obs, task)
            x = x0
            for i in range(baseline_nfe):
                x = x + model.forward_encoded(x, torch.full((b,), i / baseline_nfe), cond) / baseline_nfe
            v_hat = x[:, :, -1].mean(1)
            w = torch.exp((y - v_hat) / tau).clamp(max=clip_m)
    xs = (1 - sigma)[:, None, None] * x0 + sigma[:, None, None] * x1
    v = model.forward_encoded(xs, sigma, model.encode(obs, task))
    sq = (v - (x1 - x0)).pow(2) / (H * (DA + 1))
    ea, es = sq[:, :, :DA].sum((1, 2)), sq[:, :, DA].sum(1)
    loss = (w * ea).mean() + es.mean() if mode == "decoupled" else ea.mean()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()


@torch.no_grad()
def decide(model, obs, task, k, nfe=10):
    cond = model.encode(obs, task).repeat(k, 1)
    x = torch.randn(k, H, DA + 1)
    for i in range(nfe):
        x = x + model.forward_encoded(x, torch.full((k,), i / nfe), cond) / nfe
    scores = x[:, :, -1].mean(1)
    best = int(scores.argmax())
    return x[best, :, :DA], scores, best


def main():
    global D, DEPTH, MLP_RATIO
    ap = argparse.ArgumentParser()
    ap.add_argument("--backbone", choices=["transformer", "residual_mlp"], default="transformer")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--decisions", type=int, default=50)
    ap.add_argument("--d-model", type=int, default=None)
    ap.add_argument("--depth", type=int, default=None)
    a = ap.parse_args()
    residual = a.backbone == "residual_mlp"
    # The learner's default network is 512 wide, 3 blocks of ratio 1 (learner/src/config.rs).
    D = a.d_model or (512 if residual else D)
    DEPTH = a.depth or (3 if residual else DEPTH)
    MLP_RATIO = 1 if residual else MLP
    field = ResidualMlpField if residual else VelocityField
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {a.backbone}, d_model {D}, depth {DEPTH}")
    batch = (torch.rand(128, OBS) * 2 - 1, torch.randint(0, TASKS, (128,)), torch.rand(128, H, DA) * 2 - 1,
             torch.randint(0, 2, (128,)).float())
    print("| loss mode | train steps/s (batch 128) | ms/step (median) |\n|---|---|---|")
    rates = {}
    for name, mode, nfe in [("bc", "bc", 1), ("decoupled", "decoupled", 1), ("decoupled_nfe20_baseline", "decoupled", 20)]:
        model = field()
        opt = torch.optim.AdamW(model.parameters(), lr=3e-4, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-10)
        times = []
        for i in range(a.steps + 3):
            s = time.perf_counter()
            train_step(model, opt, batch, mode, nfe)
            if i >= 3:
                times.append(time.perf_counter() - s)
        m = statistics.median(times)
        rates[name] = 1 / m
        print(f"| {name} | {1 / m:.2f} | {m * 1e3:.1f} |")
    print(f"params {sum(p.numel() for p in model.parameters())}")
    model.eval()
    obs, task = torch.rand(1, OBS), torch.zeros(1, dtype=torch.long)
    print("| K | decision latency ms (median, NFE 10) |\n|---|---|")
    for k in [1, 2, 4, 8, 16]:
        lat = []
        for i in range(a.decisions + 3):
            s = time.perf_counter()
            decide(model, obs, task, k)
            if i >= 3:
                lat.append((time.perf_counter() - s) * 1e3)
        print(f"| {k} | {statistics.median(lat):.2f} |")


if __name__ == "__main__":
    main()
