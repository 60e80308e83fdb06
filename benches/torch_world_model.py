"""PyTorch reference for `cargo bench --bench world_model`: the identical U-Net (1 block per
level, AdaGN conditioning, 18 input channels, 42-wide two-hot action, optionally tiled as extra
input planes) with the same EDM loss, timed the same way on 2 threads.
Usage: torch_world_model.py ACTIVATION CHANNELS COND PLANES, e.g. `silu 16,32 32 1`
(the U-Net's nonlinearity, channels per level, conditioning width, action planes 0/1, as in
burn). Exits 1 without torch."""
import math
import sys
import time

try:
    import torch
    import torch.nn as nn
    import torch.nn.functional as F
except ImportError:
    print("torch is not installed", file=sys.stderr)
    sys.exit(1)

torch.set_num_threads(2)
torch.manual_seed(0)
ARGS = sys.argv[1:5]
ARGS += ["silu", "16,32", "32", "1"][len(ARGS):]  # defaults for the arguments not given
NAME, CHANNELS, COND, PLANES = ARGS
SIZE, CH, COND, IN_CH, ACT = 32, [int(c) for c in CHANNELS.split(",")], int(COND), 18, 42
PLANES = PLANES == "1"
SIGMA_DATA = 0.5
ACTIVATION = {"silu": F.silu, "hard_swish": F.hardswish}[NAME]


def conv3(cin, cout, stride=1):
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1)


class ResBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.norm1, self.conv1 = nn.GroupNorm(min(8, cin), cin), conv3(cin, cout)
        self.ada = nn.Linear(COND, 2 * cout)
        self.norm2, self.conv2 = nn.GroupNorm(min(8, cout), cout), conv3(cout, cout)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else None

    def forward(self, x, cond):
        h = self.conv1(ACTIVATION(self.norm1(x)))
        scale, shift = self.ada(cond)[:, :, None, None].chunk(2, dim=1)
        h = self.conv2(ACTIVATION(self.norm2(h) * (scale + 1) + shift))
        return h + (self.skip(x) if self.skip is not None else x)


class UNet(nn.Module):
    def __init__(self):
        super().__init__()
        n = len(CH)
        self.noise_in, self.noise_out = nn.Linear(64, COND), nn.Linear(COND, COND)
        self.cond_in = nn.Linear(ACT, COND)
        self.conv_in = conv3(IN_CH + (ACT if PLANES else 0), CH[0])
        self.down = nn.ModuleList()
        self.down_rs = nn.ModuleList()
        for i in range(n):
            self.down.append(ResBlock(CH[0] if i == 0 else CH[i - 1], CH[i]))
            self.down_rs.append(conv3(CH[i], CH[i], 2) if i + 1 < n else nn.Identity())
        self.mid = nn.ModuleList([ResBlock(CH[-1], CH[-1]), ResBlock(CH[-1], CH[-1])])
        self.up = nn.ModuleList()
        self.up_rs = nn.ModuleList()
        for i in reversed(range(n)):
            below = CH[i + 1] if i + 1 < n else CH[-1]
            self.up_rs.append(conv3(below, below) if i + 1 < n else nn.Identity())
            self.up.append(ResBlock(below + CH[i], CH[i]))
        self.norm_out, self.conv_out = nn.GroupNorm(8, CH[0]), conv3(CH[0], 3)
        half = 32
        self.register_buffer("freqs", torch.tensor([math.exp(-math.log(10000.0) * k / half) * 1000.0 for k in range(half)]))

    def forward(self, x, c_noise, act):
        arg = c_noise[:, None] * self.freqs[None]
        noise = self.noise_out(ACTIVATION(self.noise_in(torch.cat([arg.sin(), arg.cos()], 1))))
        cond = ACTIVATION(noise + self.cond_in(act))
        if PLANES:
            x = torch.cat([x, act[:, :, None, None].expand(-1, -1, x.shape[2], x.shape[3])], 1)
        h = self.conv_in(x)
        skips = []
        for block, rs in zip(self.down, self.down_rs):
            h = block(h, cond)
            skips.append(h)
            h = rs(h)
        for block in self.mid:
            h = block(h, cond)
        for i, (block, rs) in enumerate(zip(self.up, self.up_rs)):
            if i > 0:
                h = rs(F.interpolate(h, scale_factor=2.0, mode="nearest"))
            h = block(torch.cat([h, skips.pop()], 1), cond)
        return self.conv_out(ACTIVATION(self.norm_out(h)))


def precond(sigma):
    s2 = sigma**2 + SIGMA_DATA**2
    return 1 / s2.sqrt(), SIGMA_DATA**2 / s2, sigma * SIGMA_DATA / s2.sqrt(), sigma.log() / 4


net = UNet()
opt = torch.optim.Adam(net.parameters(), lr=3e-4)
B = 16
target = torch.randn(B, 3, SIZE, SIZE) * 0.5
context = torch.randn(B, IN_CH - 3, SIZE, SIZE) * 0.5
act = torch.rand(B, ACT)


def train_step():
    sigma = (torch.randn(B) * 1.2 - 0.4).exp()
    c_in, c_skip, c_out, c_noise = precond(sigma)
    c_in, c_skip, c_out = (c[:, None, None, None] for c in (c_in, c_skip, c_out))
    noisy = target + torch.randn_like(target) * sigma[:, None, None, None]
    goal = (target - c_skip * noisy) / c_out
    out = net(torch.cat([noisy * c_in, context], 1), c_noise, act)
    loss = F.mse_loss(out, goal)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return loss.item()


for _ in range(3):
    train_step()
# Best of three rounds of ten steps, as the burn side is timed.
n = 10
best = float("inf")
for _ in range(3):
    t = time.perf_counter()
    for _ in range(n):
        train_step()
    best = min(best, (time.perf_counter() - t) / n)
print(f"  torch {torch.__version__.split('+')[0]:<7} train step (batch 16)      {best:>8.3f} s")

Bi = 32
ctx = torch.zeros(Bi, IN_CH - 3, SIZE, SIZE)
acts = torch.zeros(Bi, ACT)
with torch.no_grad():
    for steps in (3, 1):
        sig = [(5.0 ** (1 / 7) + i / max(steps - 1, 1) * (0.002 ** (1 / 7) - 5.0 ** (1 / 7))) ** 7 for i in range(steps)] + [0.0]
        if steps == 1:
            sig = [5.0, 0.0]

        def sample():
            x = torch.randn(Bi, 3, SIZE, SIZE) * sig[0]
            for s, s_next in zip(sig[:-1], sig[1:]):
                sigma = torch.full((Bi,), s)
                c_in, c_skip, c_out, c_noise = precond(sigma)
                den = x * c_skip[:, None, None, None] + net(torch.cat([x * c_in[:, None, None, None], ctx], 1), c_noise, acts) * c_out[:, None, None, None]
                x = x + (x - den) / s * (s_next - s)
            return x

        sample()
        t = time.perf_counter()
        for _ in range(3):
            sample()
        print(f"  torch         imagined frames/s ({steps} step{'s' if steps > 1 else ' '}) {Bi / ((time.perf_counter() - t) / 3):>8.1f}")
