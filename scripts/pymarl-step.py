#!/usr/bin/env python3
"""pymarl's QMIX training step in Python PyTorch, on clmarl's shapes, timed.

The reference for `clmarl bench learner`'s "fused QMIX vs pymarl" ratio: pymarl's
RNNAgent (fc1, GRUCell, fc2; last action and agent id in the input), its QMixer (two-layer
hypernetworks, embed 32/64), QLearner.train's double-Q target, masked TD(0) loss, RMSprop
(lr 5e-4, alpha 0.99, eps 1e-5) and grad-norm clipping at 10, on a batch of 32 full-length
episodes (every agent alive, every action available: `bench learner`'s synthetic batches).
Shapes come from `clmarl maps --json`, so they are the arena's.

    python3 -m venv /tmp/pymarl-venv && /tmp/pymarl-venv/bin/pip install torch numpy
    /tmp/pymarl-venv/bin/python scripts/pymarl-step.py --clmarl target/release/clmarl \\
        --maps 3m,MMM2 --threads 2

Run it right after `clmarl bench learner` on the same machine and read the two as a ratio: this
machine's speed drifts over minutes.
"""
import argparse
import json
import subprocess
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class RNNAgent(nn.Module):
    def __init__(self, input_shape, hidden, n_actions):
        super().__init__()
        self.fc1 = nn.Linear(input_shape, hidden)
        self.rnn = nn.GRUCell(hidden, hidden)
        self.fc2 = nn.Linear(hidden, n_actions)
        self.hidden = hidden

    def forward(self, inputs, h):
        x = F.relu(self.fc1(inputs))
        h = self.rnn(x, h.reshape(-1, self.hidden))
        return self.fc2(h), h


class QMixer(nn.Module):
    def __init__(self, n_agents, state_dim, embed=32, hyper_embed=64):
        super().__init__()
        self.n_agents, self.state_dim, self.embed = n_agents, state_dim, embed
        self.hyper_w_1 = nn.Sequential(
            nn.Linear(state_dim, hyper_embed), nn.ReLU(), nn.Linear(hyper_embed, embed * n_agents)
        )
        self.hyper_w_final = nn.Sequential(
            nn.Linear(state_dim, hyper_embed), nn.ReLU(), nn.Linear(hyper_embed, embed)
        )
        self.hyper_b_1 = nn.Linear(state_dim, embed)
        self.V = nn.Sequential(nn.Linear(state_dim, embed), nn.ReLU(), nn.Linear(embed, 1))

    def forward(self, agent_qs, states):
        bs = agent_qs.size(0)
        states = states.reshape(-1, self.state_dim)
        agent_qs = agent_qs.view(-1, 1, self.n_agents)
        w1 = torch.abs(self.hyper_w_1(states)).view(-1, self.n_agents, self.embed)
        b1 = self.hyper_b_1(states).view(-1, 1, self.embed)
        hidden = F.elu(torch.bmm(agent_qs, w1) + b1)
        w_final = torch.abs(self.hyper_w_final(states)).view(-1, self.embed, 1)
        v = self.V(states).view(-1, 1, 1)
        return (torch.bmm(hidden, w_final) + v).view(bs, -1, 1)


def mac_out(agent, inputs, bs, n, hidden):
    """pymarl's BasicMAC over an episode batch: one GRU step per time step."""
    h = torch.zeros(bs * n, hidden)
    outs = []
    for t in range(inputs.size(1)):
        q, h = agent(inputs[:, t].reshape(bs * n, -1), h)
        outs.append(q.view(bs, n, -1))
    return torch.stack(outs, dim=1)  # [bs, T+1, n, A]


def time_map(shape, steps, batch=32, hidden=64):
    n, na, obs, state, T = (
        shape["n_agents"], shape["n_actions"], shape["obs_shape"],
        shape["state_shape"], shape["episode_limit"],
    )
    inp = obs + na + n  # obs, last action (one-hot), agent id
    agent, target_agent = RNNAgent(inp, hidden, na), RNNAgent(inp, hidden, na)
    mixer, target_mixer = QMixer(n, state), QMixer(n, state)
    target_agent.load_state_dict(agent.state_dict())
    target_mixer.load_state_dict(mixer.state_dict())
    params = list(agent.parameters()) + list(mixer.parameters())
    opt = torch.optim.RMSprop(params, lr=5e-4, alpha=0.99, eps=1e-5)
    g = torch.Generator().manual_seed(4)
    inputs = torch.rand(batch, T + 1, n, inp, generator=g)
    states = torch.rand(batch, T + 1, state, generator=g)
    actions = torch.randint(0, na, (batch, T, n, 1), generator=g)
    avail = torch.ones(batch, T + 1, n, na)
    rewards = torch.rand(batch, T, 1, generator=g)
    terminated = torch.zeros(batch, T, 1)
    mask = torch.ones(batch, T, 1)

    def step():
        out = mac_out(agent, inputs, batch, n, hidden)
        chosen = torch.gather(out[:, :-1], dim=3, index=actions).squeeze(3)
        with torch.no_grad():
            target_out = mac_out(target_agent, inputs, batch, n, hidden)[:, 1:]
        target_out[avail[:, 1:] == 0] = -9999999
        detached = out.clone().detach()
        detached[avail == 0] = -9999999
        cur_max = detached[:, 1:].max(dim=3, keepdim=True)[1]
        target_max = torch.gather(target_out, 3, cur_max).squeeze(3)
        chosen = mixer(chosen, states[:, :-1])
        target_max = target_mixer(target_max, states[:, 1:])
        targets = rewards + 0.99 * (1 - terminated) * target_max
        td = (chosen - targets.detach()) * mask
        loss = (td ** 2).sum() / mask.sum()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10)
        opt.step()

    for _ in range(2):
        step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append((time.perf_counter() - t0) * 1000)
    times.sort()
    return times[len(times) // 2]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clmarl", default="target/release/clmarl", help="the clmarl binary (for the shapes)")
    ap.add_argument("--maps", default="3m,MMM2")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    maps = {m["name"]: m for m in json.loads(subprocess.check_output([args.clmarl, "maps", "--json"]))}
    with open("/proc/cpuinfo") as f:
        cpu = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), "?")
    print(f"CPU {cpu}: pymarl's QMIX step in PyTorch {torch.__version__}, {args.threads} thread(s), "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}")
    for name in args.maps.split(","):
        ms = time_map(maps[name], args.steps)
        print(f"{name:<10} pymarl qmix  batch 32 x {maps[name]['episode_limit']} steps: {ms:7.2f} ms/train step")


if __name__ == "__main__":
    main()
