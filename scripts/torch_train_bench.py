"""A straightforward PyTorch CPU implementation of the Sparse MAF-AAE training step
(shared/model-spec.md, Algorithm 1), timed on the same shapes as `sentinel eval`, for the
side-by-side figure in scripts/bench-training.sh. One thread, like one flex pool on this box
would be unfair: torch uses all cores it is given (torch.set_num_threads from --threads)."""
import argparse, math, time
import torch
from torch import nn


class Made(nn.Module):
    def __init__(self, t):
        super().__init__()
        self.encoder = nn.Linear(t, t, bias=False)
        self.decoder = nn.Linear(t, t, bias=False)
        self.register_buffer("e_mask", torch.triu(torch.ones(t, t), 1))
        self.register_buffer("d_mask", torch.triu(torch.ones(t, t), 0))

    def forward(self, u):
        h = nn.functional.gelu(u @ (self.encoder.weight * self.e_mask).T)
        return h @ (self.decoder.weight * self.d_mask).T


class Maf(nn.Module):
    def __init__(self, t, flows=4):
        super().__init__()
        self.made_layers = nn.ModuleList(Made(t) for _ in range(flows))

    def forward(self, z):  # (B, T, L)
        u = z.transpose(1, 2)
        for m in self.made_layers:
            u = u + m(u)
        return u.transpose(1, 2)


class Generator(nn.Module):
    def __init__(self, t, n=12, h=24, l=24):
        super().__init__()
        self.lstm_e = nn.LSTM(n, h, 2, batch_first=True)
        self.mean, self.log_var = nn.Linear(h, l), nn.Linear(h, l)
        self.maf = Maf(t)
        self.lstm_d = nn.LSTM(l, h, 2, batch_first=True)
        self.rec = nn.Linear(h, n)

    def encode(self, x):
        h, _ = self.lstm_e(x)
        return self.mean(h), self.log_var(h)

    def encoder_params(self):
        return [*self.lstm_e.parameters(), *self.mean.parameters(), *self.log_var.parameters(), *self.maf.parameters()]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--windows", type=int, default=4670, help="windows per epoch")
    p.add_argument("--batch", type=int, default=160, help="windows per step (8 samples)")
    p.add_argument("--t", type=int, default=150)
    p.add_argument("--steps", type=int, default=6, help="timed steps")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    g, l = Generator(a.t), 24
    d = nn.Sequential(nn.Linear(l, 2 * l), nn.GELU(), nn.Linear(2 * l, l), nn.GELU(), nn.Linear(l, 1), nn.Sigmoid())
    og, od = torch.optim.AdamW(g.parameters(), lr=6.5e-3), torch.optim.AdamW(d.parameters(), lr=6.5e-3)
    bce = nn.BCELoss()
    x = torch.randn(a.batch, a.t, 12)
    prior = Maf(a.t)

    def step():
        mean, log_var = g.encode(x)
        std = torch.exp(log_var / 2)
        z = g.maf(mean + torch.randn_like(std) * std)
        hd, _ = g.lstm_d(z)
        x_hat = g.rec(hd)
        rec = ((x - x_hat) ** 2).sum(dim=(1, 2)).mean()
        fake = g.maf(mean + torch.randn_like(std) * std)
        l1 = sum(p.abs().sum() for p in g.encoder_params())
        loss_g = rec + 0.04 * bce(d(fake), torch.ones(a.batch, a.t, 1)) + 1e-3 * l1
        og.zero_grad(); loss_g.backward(); og.step()
        with torch.no_grad():
            real = prior(torch.randn(a.batch, a.t, l))
        loss_d = 0.5 * (bce(d(real), torch.ones(a.batch, a.t, 1)) + bce(d(fake.detach()), torch.zeros(a.batch, a.t, 1)))
        od.zero_grad(); loss_d.backward(); od.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(a.steps):
        step()
    per_step = (time.perf_counter() - t0) / a.steps
    per_window = per_step / a.batch
    print(f"pytorch {torch.__version__} threads={a.threads}: {per_step*1e3:.0f} ms per step of {a.batch} windows (T={a.t}), "
          f"{1/per_window:.0f} windows/s, epoch of {a.windows} windows ~ {per_window*a.windows:.1f} s")


if __name__ == "__main__":
    main()
