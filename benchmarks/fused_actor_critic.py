"""Per-minibatch forward + backward of the infoplane-ppo networks: separate, fused, compiled.

    python benchmarks/fused_actor_critic.py

The two untried ideas for the CartPole goal (BENCHMARKS.md (a)): actor and critic fused into one
batched network (one 4->64 linear for both first layers, one batched 2x32x32 matmul for both second
layers), and the update compiled with ``torch.compile``. 64-sample minibatches, 32-32 tanh, one
torch thread, as in the preset.
"""
import time, torch, torch.nn.functional as F
torch.set_num_threads(1)
B, D, H = 64, 4, 32
x = torch.randn(B, D)
# separate
Wa1 = torch.randn(H, D, requires_grad=True); ba1 = torch.zeros(H, requires_grad=True)
Wa2 = torch.randn(H, H, requires_grad=True); ba2 = torch.zeros(H, requires_grad=True)
Wc1 = torch.randn(H, D, requires_grad=True); bc1 = torch.zeros(H, requires_grad=True)
Wc2 = torch.randn(H, H, requires_grad=True); bc2 = torch.zeros(H, requires_grad=True)
Wah = torch.randn(2, H, requires_grad=True); bah = torch.zeros(2, requires_grad=True)
Wch = torch.randn(1, H, requires_grad=True); bch = torch.zeros(1, requires_grad=True)
def sep():
    ha = torch.tanh(F.linear(torch.tanh(F.linear(x, Wa1, ba1)), Wa2, ba2))
    hc = torch.tanh(F.linear(torch.tanh(F.linear(x, Wc1, bc1)), Wc2, bc2))
    return F.linear(ha, Wah, bah), F.linear(hc, Wch, bch)
# fused
W1 = torch.randn(2*H, D, requires_grad=True); b1 = torch.zeros(2*H, requires_grad=True)
W2 = torch.randn(2, H, H, requires_grad=True); b2 = torch.zeros(2, 1, H, requires_grad=True)
def fus():
    h = torch.tanh(F.linear(x, W1, b1)).view(B, 2, H).transpose(0, 1)  # [2,B,H]
    h = torch.tanh(torch.baddbmm(b2, h, W2.transpose(1, 2)))
    return F.linear(h[0], Wah, bah), F.linear(h[1], Wch, bch)
def bench(f, n=3000):
    for _ in range(200):
        p, v = f(); (p.sum() + v.sum()).backward()
    t = time.perf_counter()
    for _ in range(n):
        p, v = f(); (p.sum() + v.sum()).backward()
    return (time.perf_counter() - t) / n * 1e6


if __name__ == "__main__":
    for _ in range(2):
        print(f"separate {bench(sep):.0f} us   fused {bench(fus):.0f} us")
    t0 = time.perf_counter()
    csep = torch.compile(sep)
    p, v = csep(); (p.sum() + v.sum()).backward()
    print(f"compile {time.perf_counter()-t0:.1f} s")
    print(f"compiled separate {bench(csep):.0f} us")
