"""PyTorch reference of rwm's world-model training step, to run beside
`world_model_throughput.rs` (same architecture, loss, optimizer, data sizes).

    PYTHONPATH=$HOME/.cache/rwm/torch-2.13.0 python3 learner/benches/world_model_reference.py \
        [--threads 2] [--batch 1024] [--history 32] [--forecast 8] [--steps 5] [--loss nll|mse] [--device cpu|cuda]

Architecture (paper Tables S7, S8): inputs normalized [o_t, a_t] -> GRU 2 x 256 -> heads with one
hidden layer of 128 (ReLU): observation (residual mean, PETS-bounded log std), privileged
(contact logits), termination logit. Training (paper eq. 1-2, Table S10): GRU over M ground-truth
steps, then N autoregressive steps feeding back o' = mu + sigma * eps with the true action;
L = (1/N) sum_k alpha^k [Gaussian NLL + contact BCE + termination BCE] + 0.01 sum(max - min);
AdamW lr 1e-4, weight decay 1e-5.
"""
import argparse
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Head(nn.Module):
    def __init__(self, inp, hidden, out):
        super().__init__()
        self.hidden = nn.Linear(inp, hidden)
        self.out = nn.Linear(hidden, out)

    def forward(self, x):
        return self.out(F.relu(self.hidden(x)))


class WorldModel(nn.Module):
    def __init__(self, obs, act, priv, contacts, hidden=256, layers=2, head=128):
        super().__init__()
        self.contacts = contacts
        self.gru = nn.GRU(obs + act, hidden, layers, batch_first=True)
        self.obs_head = Head(hidden, head, 2 * obs)
        self.priv_head = Head(hidden, head, priv)
        self.termination_head = Head(hidden, head, 1)
        self.min_log_std = nn.Parameter(torch.full((obs,), -5.0))
        self.log_std_range = nn.Parameter(torch.full((obs,), math.log(0.5 + 5.0)))

    def bounds(self):
        return self.min_log_std, self.min_log_std + self.log_std_range.exp()

    def heads(self, features, obs_n):
        """features [B, H], obs_n [B, o] -> mean, log_std [B, o], contact logits, termination logit."""
        delta, raw = self.obs_head(features).chunk(2, dim=1)
        mean = obs_n + delta  # mu = o_t + delta
        lo, hi = self.bounds()
        log_std = hi - F.softplus(hi - raw)
        log_std = lo + F.softplus(log_std - lo)
        privileged = self.priv_head(features)
        return mean, log_std, privileged[:, : self.contacts], self.termination_head(features).squeeze(1)


def train_step(model, opt, obs_n, act_n, next_obs_n, next_priv, terminated, m, n, alpha, loss_kind):
    """Shapes: obs_n, next_obs_n [B, L, o]; act_n [B, L, a]; next_priv [B, L, c]; terminated [B, L]."""
    b = obs_n.shape[0]
    # Inner autoregression: fused GRU over the M ground-truth steps.
    out, h = model.gru(torch.cat([obs_n[:, :m], act_n[:, :m]], 2))
    pred = model.heads(out[:, -1], obs_n[:, m - 1])
    total = 0.0
    for k in range(1, n + 1):
        j = m + k - 2
        mean, log_std, contact_logits, term_logit = pred
        target = next_obs_n[:, j]
        drawn = mean + log_std.exp() * torch.randn_like(mean)  # o' = mu + sigma eps
        if loss_kind == "nll":
            z = (target - mean) * (-log_std).exp()
            l_o = (0.5 * z.square() + log_std + 0.5 * math.log(2 * math.pi)).sum() / b
        else:
            l_o = (drawn - target).square().sum() / b
        l_c = F.binary_cross_entropy_with_logits(contact_logits, next_priv[:, j, : model.contacts], reduction="sum") / b
        l_t = F.binary_cross_entropy_with_logits(term_logit, terminated[:, j])
        total = total + alpha**k * (l_o + l_c + l_t)
        if k < n:
            x = torch.cat([drawn, act_n[:, j + 1]], 1).unsqueeze(1)
            out, h = model.gru(x, h)  # one step, sequence length 1
            pred = model.heads(out[:, 0], drawn)
    lo, hi = model.bounds()
    loss = total / n + 0.01 * (hi - lo).sum()
    opt.zero_grad()
    loss.backward()
    opt.step()
    return loss.item()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--history", type=int, default=32)
    p.add_argument("--forecast", type=int, default=8)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--loss", choices=["nll", "mse"], default="nll")
    p.add_argument("--device", default="cpu")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    obs, act, priv, contacts = 45, 12, 8, 8
    dev = torch.device(a.device)
    model = WorldModel(obs, act, priv, contacts).to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-5)
    length = a.history + a.forecast - 1
    obs_n = torch.randn(a.batch, length, obs, device=dev)
    act_n = torch.randn(a.batch, length, act, device=dev)
    next_obs_n = torch.randn(a.batch, length, obs, device=dev)
    next_priv = (torch.rand(a.batch, length, priv, device=dev) > 0.5).float()
    terminated = torch.zeros(a.batch, length, device=dev)
    print(
        f"world_model_reference (PyTorch {torch.__version__}): device {a.device}, threads {torch.get_num_threads()}, "
        f"batch {a.batch}, M {a.history}, N {a.forecast}, GRU 2x256, heads 128, obs {obs} act {act} priv {priv}, loss {a.loss}"
    )
    args = (model, opt, obs_n, act_n, next_obs_n, next_priv, terminated, a.history, a.forecast, 1.0, a.loss)
    train_step(*args)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(a.steps):
        train_step(*args)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - start
    print(
        f"train_step: {a.steps * a.batch / seconds:.1f} windows/s "
        f"({seconds / a.steps:.3f} s per step of {a.batch} windows, {a.steps} steps)"
    )


if __name__ == "__main__":
    main()
