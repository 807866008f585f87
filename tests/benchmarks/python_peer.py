#!/usr/bin/python3
"""The peer: what a user would write instead of the service, in PyTorch.

The same network as the C++ model library's default (model/options.h, paper
preset): a conv encoder 16-32-64-64 (stride-2 3x3, ReLU) on 64x64 frames,
projected to 512; learned camera tokens and sin-cos time positions; 3 pre-LN
causal transformer blocks (8 heads, 4x MLP) over a 4-step window; a final
LayerNorm; the reward head (window tokens + subtask embedding -> 512 -> 1).
Written the way a careful Python user would: inference_mode, the new frame
encoded once per stream step, a cache of the last window's tokens, batched
windows for whole episodes.

Measures, on the threads given (default 2):
  - a stream step (encode the new frame, run the window, reward): p50 / p99;
  - batched windows per second at 32 and 256 windows per forward;
  - a training step at batch 32 with the shapes of the C++ trainer's two
    estimators (per-element canonical samples: 320 windows over 393 distinct
    frames; a pool of 64: 128 windows over 285 frames): forward, a loss of
    the same cost (squared error on the rewards plus a similarity term),
    backward and AdamW;
  - with --main_job_training STEPS, only the main job's training step (the
    quick preset's network, two cameras, the alternating schedule) in fp32
    and in bf16 autocast: train_benchmark's peer.
Prints a Markdown table; tests/benchmarks/run_benchmarks.sh runs it beside
model_benchmark so docs/BENCHMARKS.md shows both from one run.

Needs Debian's python3-torch (`apt-get install python3-torch`), run with
/usr/bin/python3 (the python3 on PATH may not see Debian's packages).
"""
import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def sincos_1d(length, dim):
    pos = torch.arange(length, dtype=torch.float32).unsqueeze(1)
    k = torch.arange(dim // 2, dtype=torch.float32).unsqueeze(0)
    angles = pos * torch.pow(10000.0, -k / (dim // 2))
    return torch.cat([torch.sin(angles), torch.cos(angles)], 1)


class Block(nn.Module):
    def __init__(self, dim, heads, ff_mult):
        super().__init__()
        self.heads = heads
        self.ln1, self.ln2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.fc1 = nn.Linear(dim, ff_mult * dim)
        self.fc2 = nn.Linear(ff_mult * dim, dim)

    def forward(self, x, allowed):
        b, l, d = x.shape
        q, k, v = self.qkv(self.ln1(x)).chunk(3, 2)
        split = lambda t: t.view(b, l, self.heads, d // self.heads).transpose(1, 2)
        q, k, v = split(q), split(k), split(v)
        att = q @ k.transpose(2, 3) / math.sqrt(d // self.heads)
        att = att.masked_fill(~allowed.unsqueeze(1), float("-inf")).softmax(-1)
        y = (att @ v).transpose(1, 2).reshape(b, l, d)
        h = x + self.proj(y)
        return h + self.fc2(F.relu(self.fc1(self.ln2(h))))


class Reds(nn.Module):
    def __init__(self, cameras=1, window=4, dim=512, layers=3, heads=8, ff_mult=4, frame=64):
        super().__init__()
        convs, c_in, size = [], 3, frame
        for c in (16, 32, 64, 64):
            convs += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.ReLU()]
            c_in, size = c, (size + 1) // 2
        self.encoder = nn.Sequential(*convs)
        self.project = nn.Linear(c_in * size * size, dim)
        self.camera_emb = nn.Parameter(torch.randn(cameras, dim) * 0.02)
        self.register_buffer("time_pos", sincos_1d(window, dim))
        self.blocks = nn.ModuleList([Block(dim, heads, ff_mult) for _ in range(layers)])
        self.ln_f = nn.LayerNorm(dim)
        self.adapter = nn.Sequential(nn.Linear(dim, 1024), nn.ReLU(), nn.Linear(1024, dim))
        self.head = nn.Sequential(nn.Linear(window * cameras * dim + dim, 512), nn.ReLU(),
                                  nn.Linear(512, 1))
        self.window, self.cameras, self.dim = window, cameras, dim

    def encode(self, frames):  # (N, 3, S, S) in [0, 1] -> (N, D)
        return self.project(self.encoder(frames - 0.5).flatten(1))

    def temporal(self, tokens, pad):  # (B, K, C, D), (B, K) -> (B, L, D)
        b, k, c, d = tokens.shape
        x = (tokens + self.camera_emb.view(1, 1, c, d) + self.time_pos[:k].view(1, k, 1, d))
        x = x.reshape(b, k * c, d)
        l = k * c
        pad_pos = pad.repeat_interleave(c, 1)
        causal = torch.ones(l, l, dtype=torch.bool).tril()
        allowed = (causal.unsqueeze(0) & ~pad_pos.unsqueeze(1)) | torch.eye(l, dtype=torch.bool)
        for block in self.blocks:
            x = block(x, allowed)
        return self.ln_f(x)

    def reward(self, temporal, z):  # (B, L, D), (B, D) -> (B)
        return self.head(torch.cat([temporal.flatten(1), z], 1)).squeeze(1)


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q / 100.0 * len(values)))]


def stream_step_ms(net, steps, frames, z):
    """Encode the new frame, slide the cached window, score it."""
    cache = []
    times = []
    pad = torch.zeros(1, net.window, dtype=torch.bool)
    for t in range(steps):
        start = time.perf_counter()
        token = net.encode(frames[t % len(frames)].unsqueeze(0))  # (1, D)
        cache = (cache + [token])[-net.window:]
        window = [cache[0]] * (net.window - len(cache)) + cache
        pad = torch.zeros(1, net.window, dtype=torch.bool)
        pad[0, : net.window - len(cache)] = True
        tokens = torch.stack(window, 1).unsqueeze(2)  # (1, K, 1, D)
        temporal = net.temporal(tokens, pad)
        v = temporal[:, -1]
        sim = (F.normalize(v, dim=1) @ F.normalize(z, dim=1).t() + 1) / 2
        chosen = int(sim.argmax(1))
        float(net.reward(temporal, z[chosen : chosen + 1]))
        times.append((time.perf_counter() - start) * 1e3)
    return times[10:]


def windows_per_second(net, batch, seconds, z):
    frames = torch.rand(batch, 3, 64, 64)
    index = torch.arange(batch).unsqueeze(1) - (net.window - 1) + torch.arange(net.window)
    pad = index < 0
    index = index.clamp(min=0)
    def one():
        tokens = net.encode(frames)
        windows = tokens[index.flatten()].view(batch, net.window, 1, -1)
        temporal = net.temporal(windows, pad)
        net.reward(temporal, z[:1].expand(batch, -1))
    one()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        one()
        calls += 1
    return calls * batch / (time.perf_counter() - start)


def training_steps_per_second(net, windows, frames, steps):
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=0.02)
    pixels = torch.rand(frames, 3, 64, 64)
    index = torch.randint(0, frames, (windows, net.window))
    pad = torch.zeros(windows, net.window, dtype=torch.bool)
    target = torch.rand(windows)
    text = torch.randn(3, net.dim)
    net.train()
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        tokens = net.encode(pixels)
        temporal = net.temporal(tokens[index.flatten()].view(windows, net.window, 1, -1), pad)
        z = text + net.adapter(text)
        reward = net.reward(temporal, z[torch.arange(windows) % 3])
        v = F.normalize(temporal[:, -1], dim=1)
        sim = v @ F.normalize(z, dim=1).t()
        loss = F.mse_loss(reward, target) + F.cross_entropy(sim / 0.1, torch.arange(windows) % 3)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        times.append(time.perf_counter() - start)
    net.eval()
    return 1.0 / statistics.median(times[2:])


def main_job_training_steps_per_second(steps, bf16):
    """The main job's training step (scripts/demo.sh: the quick preset's
    network, 1 layer and 4 heads, front + wrist cameras, batch 32, canonical
    pool 64, the alternating schedule): reward steps of 124 windows over 920
    distinct frames alternating with contrastive steps of 32 windows over 250
    (the shapes the C++ trainer logs on push). bf16: the trunk (encoder,
    projection, transformer) under torch.autocast("cpu", bfloat16), the head
    and the loss in fp32, as the C++ trainer's train_precision bf16 does."""
    net = Reds(cameras=2, layers=1, heads=4)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-4, weight_decay=0.02)
    text = torch.randn(3, net.dim)
    shapes = [(124, 920), (32, 250)]
    inputs = []
    for windows, frames in shapes:
        inputs.append((torch.rand(frames, 3, 64, 64), torch.randint(0, frames, (windows, net.window, 2)),
                       torch.zeros(windows, net.window, dtype=torch.bool), torch.rand(windows)))
    net.train()
    times = []
    for i in range(steps):
        pixels, index, pad, target = inputs[i % 2]
        windows = index.shape[0]
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            tokens = net.encode(pixels)
            temporal = net.temporal(tokens[index.flatten()].view(windows, net.window, 2, -1), pad)
            z = text + net.adapter(text)
        temporal, z = temporal.float(), z.float()
        if i % 2 == 0:  # the reward terms
            loss = F.mse_loss(net.reward(temporal, z[torch.arange(windows) % 3]), target)
        else:  # the contrastive term
            v = F.normalize(temporal[:, -1], dim=1)
            loss = F.cross_entropy(v @ F.normalize(z, dim=1).t() / 0.1, torch.arange(windows) % 3)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        times.append(time.perf_counter() - start)
    timed = times[4:] if len(times) > 8 else times
    return len(timed) / sum(timed)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--stream_steps", type=int, default=400)
    parser.add_argument("--train_steps", type=int, default=8)
    parser.add_argument("--main_job_training", type=int, default=0, metavar="STEPS",
                        help="only the main job's training step, fp32 then bf16, STEPS steps each "
                             "(tests/benchmarks/train_benchmark.cc's peer)")
    args = parser.parse_args()
    if args.main_job_training > 0:
        torch.set_num_threads(args.threads)
        torch.manual_seed(1)
        print(f"# python peer: PyTorch {torch.__version__}, {args.threads} thread(s), the main job's "
              f"training step\n\n| peer precision | steps/s |\n|---|---|")
        for bf16 in (False, True):
            rate = main_job_training_steps_per_second(args.main_job_training, bf16)
            print(f"| {'bf16' if bf16 else 'fp32'} | {rate:.2f} |")
        return
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    net = Reds().eval()
    z = torch.randn(3, 512)
    params = sum(p.numel() for p in net.parameters()) / 1e6
    print(f"# python peer: PyTorch {torch.__version__}, {args.threads} thread(s), "
          f"{params:.2f} M parameters\n")
    print("| peer workload | result |\n|---|---|")
    frames = torch.rand(64, 3, 64, 64)
    with torch.inference_mode():
        times = stream_step_ms(net, args.stream_steps, frames, z)
        print(f"| stream step p50 | {statistics.median(times):.3f} ms |")
        print(f"| stream step p99 | {percentile(times, 99):.3f} ms |")
        for batch in (32, 256):
            print(f"| batched windows, {batch} per forward | "
                  f"{windows_per_second(net, batch, args.seconds, z):.0f} windows/s |")
    for windows, frames_per_step, name in ((320, 393, "canonical per element"),
                                           (128, 285, "canonical pool 64")):
        rate = training_steps_per_second(net, windows, frames_per_step, args.train_steps)
        print(f"| training step, batch 32, {name} ({windows} windows, {frames_per_step} frames) | "
              f"{rate:.2f} steps/s ({1e3 / rate:.0f} ms) |")


if __name__ == "__main__":
    main()
