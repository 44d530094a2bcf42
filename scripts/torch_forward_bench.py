"""A PyTorch CPU forward of the Sparse MAF-AAE generator with Sentinel's exported weights
(PyTorch state_dict names, masks already applied), deterministic (eps = 0), batch 1, one
thread, inference mode: the side-by-side figure of `sentinel bench scorer --torch`.
Prints one JSON line: latency figures in ms and the reconstruction of a fixed probe window
x[t, c] = sin(0.1 t + c), which the bench compares with the agent's scorer (parity)."""
import argparse, json, time
import torch
from torch import nn
from safetensors.torch import load_file


class Made(nn.Module):
    def __init__(self, t):
        super().__init__()
        self.encoder = nn.Linear(t, t, bias=False)
        self.decoder = nn.Linear(t, t, bias=False)

    def forward(self, u):  # masks are already applied to the exported weights
        return self.decoder(nn.functional.gelu(self.encoder(u)))


class Maf(nn.Module):
    def __init__(self, t, flows):
        super().__init__()
        self.made_layers = nn.ModuleList(Made(t) for _ in range(flows))

    def forward(self, z):  # (B, T, L): the flows act along time
        u = z.transpose(1, 2)
        for m in self.made_layers:
            u = u + m(u)
        return u.transpose(1, 2)


class Encoder(nn.Module):
    def __init__(self, t, n, h, l, layers, flows):
        super().__init__()
        self.lstm = nn.LSTM(n, h, layers, batch_first=True)
        self.mean, self.log_var = nn.Linear(h, l), nn.Linear(h, l)
        self.maf = Maf(t, flows)


class Decoder(nn.Module):
    def __init__(self, n, h, l, layers):
        super().__init__()
        self.lstm = nn.LSTM(l, h, layers, batch_first=True)
        self.reconstruction = nn.Linear(h, n)


class Generator(nn.Module):
    def __init__(self, t, n=12, h=24, l=24, layers=2, flows=4):
        super().__init__()
        self.encoder = Encoder(t, n, h, l, layers, flows)
        self.decoder = Decoder(n, h, l, layers)

    def forward(self, x):
        h, _ = self.encoder.lstm(x)
        z = self.encoder.maf(self.encoder.mean(h))
        hd, _ = self.decoder.lstm(z)
        return self.decoder.reconstruction(hd)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--weights", required=True)
    p.add_argument("--t", type=int, required=True)
    p.add_argument("--windows", type=int, default=2000)
    a = p.parse_args()
    torch.set_num_threads(1)
    state = load_file(a.weights)
    flows = len({k.split(".")[3] for k in state if ".made_layers." in k})
    g = Generator(a.t, flows=flows)
    g.load_state_dict(state, strict=True)
    g.eval()
    torch.manual_seed(0)
    pool = [torch.randn(1, a.t, 12) for _ in range(64)]
    ms = []
    with torch.inference_mode():
        for x in pool * 3:
            g(x)  # warm-up
        for i in range(a.windows):
            t0 = time.perf_counter()
            g(pool[i % 64])
            ms.append((time.perf_counter() - t0) * 1e3)
    ms.sort()
    # A fixed window for the parity check on the Rust side: x[t, c] = sin(0.1 t + c).
    t_idx = torch.arange(a.t, dtype=torch.float32).unsqueeze(1)
    c_idx = torch.arange(12, dtype=torch.float32).unsqueeze(0)
    probe = torch.sin(0.1 * t_idx + c_idx).unsqueeze(0)
    with torch.inference_mode():
        probe_rec = g(probe)[0].flatten().tolist()
    print(json.dumps({
        "probe_reconstruction": probe_rec,
        "torch": torch.__version__,
        "windows": a.windows,
        "mean_ms": sum(ms) / len(ms),
        "median_ms": ms[len(ms) // 2],
        "p99_ms": ms[min(len(ms) - 1, round(0.99 * (len(ms) - 1)))],
    }))


if __name__ == "__main__":
    main()
