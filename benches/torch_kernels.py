"""PyTorch reference for `cargo bench --bench kernels`: the same ops on the same shapes, forward
and backward of a random linear function of the output, on 2 threads, best of three rounds.
Prints one `torch OP SECONDS` line per op. Exits 1 without torch."""
import sys
import time

try:
    import torch
    import torch.nn.functional as F
except ImportError:
    print("torch is not installed", file=sys.stderr)
    sys.exit(1)

torch.set_num_threads(2)
torch.manual_seed(0)
B, C, S = 16, 32, 32


def timed(name, make):
    inputs, run = make()
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(20):
            out = run(*inputs)
            out.backward(torch.ones_like(out) * 0.5)
        best = min(best, (time.perf_counter() - start) / 20)
    print(f"torch {name} {best:.6f}")


def conv(stride):
    def make():
        x = torch.randn(B, C, S, S, requires_grad=True)
        w = torch.randn(C, C, 3, 3, requires_grad=True)
        b = torch.randn(C, requires_grad=True)
        return (x, w, b), lambda x, w, b: F.conv2d(x, w, b, stride=stride, padding=1)
    return make


def norm_act():
    x = torch.randn(B, C, S, S, requires_grad=True)
    g = torch.randn(C, requires_grad=True)
    b = torch.randn(C, requires_grad=True)
    s = torch.randn(B, C, requires_grad=True)
    t = torch.randn(B, C, requires_grad=True)
    run = lambda x, g, b, s, t: F.silu(
        F.group_norm(x, 8, g, b) * (s[:, :, None, None] + 1) + t[:, :, None, None]
    )
    return (x, g, b, s, t), run


def silu():
    x = torch.randn(B, C, S, S, requires_grad=True)
    return (x,), F.silu


timed("conv3x3", conv(1))
timed("conv3x3_stride2", conv(2))
timed("norm_act", norm_act)
timed("silu", silu)
