"""The same SDF4CHD training step in PyTorch (the baseline of benches/train_step.rs).

Same architecture as src/model/network.rs (positional encodings 6 and 4 with
the x2 + 2.01 map, type encoder, Lipschitz type decoder, flow on PE4 * grid
sample, 5 Euler steps, correction, output activation), same loss, Adam
betas (0.5, 0.999). Prints the median seconds per step.
"""
import argparse
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def pe(x, freqs):
    parts = [x]
    for k in range(freqs):
        parts += [torch.sin(2.0**k * x), torch.cos(2.0**k * x)]
    return torch.cat(parts, -1) * 2.0 + 2.01


def act(x):
    return torch.maximum(torch.minimum(x, 0.05 * x + 0.99), 0.05 * x)


class Lip(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.lin = nn.Linear(i, o)
        nn.init.xavier_uniform_(self.lin.weight)
        nn.init.zeros_(self.lin.bias)
        self.c = nn.Parameter(self.lin.weight.abs().sum(1).max().detach().clone())

    def forward(self, x):
        sp = F.softplus(self.c)
        rows = self.lin.weight.abs().sum(1, keepdim=True)
        return F.linear(x, self.lin.weight * torch.clamp(sp / rows, max=1.0), self.lin.bias)


def mlp(i, w, hidden, o):
    dims = [i] + [w] * (hidden + 1) + [o]
    return nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:])])


def run(layers, x, first, slope):
    for n, l in enumerate(layers):
        x = l(x)
        if n < len(layers) - 1:
            x = F.leaky_relu(x, first if n == 0 else slope)
    return x


class Net(nn.Module):
    def __init__(self, w, hidden):
        super().__init__()
        self.enc = mlp(6, w, hidden, 32)
        dims = [71] + [w] * (hidden + 1) + [7]
        self.dec = nn.ModuleList([Lip(a, b) for a, b in zip(dims[:-1], dims[1:])])
        self.flow = mlp(27, w, hidden, 3)
        self.corr = mlp(27, w, hidden, 1)

    def grid_mlp(self, layers, p, grid):
        z = F.grid_sample(grid, p[:, :, None, None, :], align_corners=True, padding_mode="border")
        z = z[:, :, :, 0, 0].permute(0, 2, 1)
        return run(layers, pe(p, 4) * z, 0.2, 0.2)

    def forward(self, p, d, zs, zds):
        zt = run(self.enc, d, 0.02, 0.01)
        gs, gds = F.instance_norm(zs), F.instance_norm(zds)
        x = p
        for _ in range(5):
            x = x - 0.2 * self.grid_mlp(self.flow, x, gs)
        pt = torch.tanh(x)
        h = torch.cat([pe(pt, 6), zt[:, None, :].expand(-1, p.shape[1], -1)], -1)
        for n, l in enumerate(self.dec):
            h = l(h)
            if n < len(self.dec) - 1:
                h = F.leaky_relu(h, 0.01)
        s1 = h + self.grid_mlp(self.corr, p, gds)
        lip = torch.stack([F.softplus(l.c) for l in self.dec]).prod()
        return act(h), act(s1), lip


def main():
    ap = argparse.ArgumentParser()
    for k, v in [("width", 128), ("hidden", 4), ("batch", 4), ("points", 4096), ("steps", 5), ("threads", 2)]:
        ap.add_argument(f"--{k}", type=int, default=v)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = Net(a.width, a.hidden)
    zs = nn.Parameter(torch.randn(a.batch, 27, 4, 4, 4) * 0.01)
    zds = nn.Parameter(torch.randn(a.batch, 27, 4, 4, 4) * 0.01)
    opt = torch.optim.Adam(list(net.parameters()) + [zs, zds], lr=1e-4, betas=(0.5, 0.999))
    p = torch.rand(a.batch, a.points, 3) * 2 - 1
    occ = torch.rand(a.batch, a.points, 7).round()
    d = torch.rand(a.batch, 6).round()
    times = []
    for i in range(a.steps + 1):
        t = time.perf_counter()
        s0, s1, lip = net(p, d, zs, zds)
        loss = 2 * ((s1 - occ) ** 2).mean() + 2 * ((s0 - occ) ** 2).mean() + 0.01 * ((zs**2).mean() + (zds**2).mean()) + 1e-8 * lip
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i > 0:
            times.append(time.perf_counter() - t)
    times.sort()
    print(times[len(times) // 2])


if __name__ == "__main__":
    main()
