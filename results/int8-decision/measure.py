"""int8 convolutions for the decision's trunk on this CPU: speed against fp32, and how far the decisions move.

Run from the repository root: `python results/int8-decision/measure.py [--rounds 3] [--repeats 40]`.

The shipped network (`models/default`, `narrow`) is copied, and its trunk is rebuilt with PyTorch's eager static
quantization (the x86 engine: int8 weights per output channel, uint8 activations; each conv fused with the ReLU
after it, the residual and skip additions as quantized add-ReLU, the heads' bilinear upsampling on quantized
tensors). It is calibrated on the 16 rotated inputs of eight synthetic tabletops (seeds 0-7, the policy bench's
scenes), and every figure is taken on other scenes (seeds 100-131). Everything outside the trunk is the agent's
own code: the rotations, the masks and the arg-max, so the decisions timed are `DQNAgent.decide` with only the
network swapped. The two networks are alternated in one process, `repeats` decisions a side per round.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.ao.quantization as tq
import torch.nn as nn
import torch.nn.functional as F

from cell_contract.allocator import keep_freed_memory
from cell_contract.files import atomic_write_json
from grasp_cell.baselines.actors import load_network
from policy_node.acting import valid_masks
from policy_node.image_warps import sample
from policy_node.network import Trunk
from policy_node.policy_bench import synthetic_tabletop

HERE = Path(__file__).resolve().parent
CALIBRATION_SEEDS = range(8)
EVALUATION_SEEDS = range(100, 132)


class QuantizableTrunk(nn.Module):
    """The same layers as `policy_node.network.Trunk`, arranged so eager quantization can fuse and convert them."""

    def __init__(self, trunk: Trunk) -> None:
        super().__init__()
        if any(not isinstance(m, nn.Conv2d) for m in (trunk.down2, *trunk.head_coarse)):
            raise ValueError("only the plain-convolution presets (narrow, small) are rebuilt")
        self.quant, self.dequant = tq.QuantStub(), tq.DeQuantStub()
        self.down1 = nn.Sequential(copy.deepcopy(trunk.down1), nn.ReLU())
        self.down2 = nn.Sequential(copy.deepcopy(trunk.down2), nn.ReLU())
        self.blocks = nn.ModuleList()
        for block in trunk.blocks:
            first = nn.Sequential(copy.deepcopy(block.conv1), nn.ReLU())
            self.blocks.append(nn.ModuleList([first, copy.deepcopy(block.conv2)]))
        self.block_adds = nn.ModuleList([nn.quantized.FloatFunctional() for _ in trunk.blocks])
        self.head_coarse = copy.deepcopy(trunk.head_coarse)
        self.skips = nn.ModuleList()
        for weight, bias in zip(trunk.skip.weight.chunk(trunk.num_primitives, 0), trunk.skip.bias.chunk(trunk.num_primitives, 0)):
            skip = nn.Conv2d(weight.shape[1], weight.shape[0], 1)
            skip.weight.data.copy_(weight)
            skip.bias.data.copy_(bias)
            self.skips.append(skip)
        self.head_adds = nn.ModuleList([nn.quantized.FloatFunctional() for _ in trunk.head_coarse])
        self.head_out = copy.deepcopy(trunk.head_out)

    def fuse(self) -> None:
        for seq in (self.down1, self.down2, *(b[0] for b in self.blocks)):
            tq.fuse_modules(seq, ["0", "1"], inplace=True)

    def forward(self, x: torch.Tensor, heads=None) -> torch.Tensor:
        fine = self.down1(self.quant(x))
        coarse = self.down2(fine)
        for (first, second), add in zip(self.blocks, self.block_adds):
            coarse = add.add_relu(coarse, second(first(coarse)))
        outs = []
        for k in range(len(self.head_coarse)) if heads is None else heads:
            up = F.interpolate(self.head_coarse[k](coarse), scale_factor=2, mode="bilinear", align_corners=False)
            outs.append(self.dequant(self.head_out[k](self.head_adds[k].add_relu(up, self.skips[k](fine)))))
        return torch.cat(outs, 1)


def rotated_inputs(agent, observations) -> list[torch.Tensor]:
    """What the trunk sees in a decision: each state's 16 rotated, padded inputs (channels last)."""
    net, inputs = agent.net, []
    for obs in observations:
        padded, _ = net.prepare(agent._input([obs]))
        r = net.cfg.num_rotations
        index = net._rotation_indices(torch.arange(r))
        inputs.append(sample(padded.expand(r, -1, -1, -1), net.grids_at(padded.shape[-1], index))
                      .contiguous(memory_format=torch.channels_last))
    return inputs


def int8_network(agent, calibration) -> nn.Module:
    torch.backends.quantized.engine = "x86"
    trunk = QuantizableTrunk(agent.net.trunk).eval()
    trunk.fuse()
    trunk.qconfig = tq.get_default_qconfig("x86")
    tq.prepare(trunk, inplace=True)
    with torch.inference_mode():
        for x in rotated_inputs(agent, calibration):
            trunk(x)
    tq.convert(trunk, inplace=True)
    network = copy.deepcopy(agent.net).eval()
    network.trunk = trunk
    return network


def agreement(agent, fp32_net, int8_net, observations) -> dict:
    """Per state: the same arg-max action or not; the fp32 value lost by taking int8's choice; Q differences."""
    same, regrets, max_abs, rel = 0, [], [], []
    for obs in observations:
        masks = valid_masks(obs.depth, agent.config)
        maps = []
        for net in (fp32_net, int8_net):
            agent.acting_net = net
            maps.append(agent._masked(agent.q_maps(obs), masks))
        fp32, int8 = maps
        a, b = int(torch.argmax(fp32)), int(torch.argmax(int8))
        same += a == b
        regrets.append(float(fp32.flatten()[a] - fp32.flatten()[b]))
        finite = torch.isfinite(fp32)
        diff = (fp32[finite] - int8[finite]).abs()
        max_abs.append(float(diff.max()))
        rel.append(float(diff.mean() / fp32[finite].abs().mean()))
    agent.acting_net = fp32_net
    return {"states": len(observations), "same_action": same, "same_action_share": same / len(observations),
            "regret_median": statistics.median(regrets), "regret_max": max(regrets),
            "q_max_abs_diff_median": statistics.median(max_abs), "q_mean_rel_diff_median": statistics.median(rel)}


def trunk_ms(trunk, inputs, repeats: int) -> list[float]:
    times = []
    with torch.inference_mode():
        for k in range(repeats):
            start = time.perf_counter()
            trunk(inputs[k % len(inputs)])
            times.append(1e3 * (time.perf_counter() - start))
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=str(HERE / "int8.json"))
    args = parser.parse_args(argv)
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    agent = load_network("default", threads=args.threads)
    fp32_net = agent.acting_net
    calibration = [synthetic_tabletop(s) for s in CALIBRATION_SEEDS]
    scenes = [synthetic_tabletop(s) for s in EVALUATION_SEEDS]
    int8_net = int8_network(agent, calibration)
    inputs = rotated_inputs(agent, scenes[:8])
    result = {"threads": args.threads, "network": agent.config.network, "engine": torch.backends.quantized.engine,
              "agreement": agreement(agent, fp32_net, int8_net, scenes), "rounds": []}
    for net in (fp32_net, int8_net):  # warm-up
        agent.acting_net = net
        for k in range(5):
            agent.decide(scenes[k])
    for _ in range(args.rounds):
        row = {}
        for name, net in (("fp32", fp32_net), ("int8", int8_net)):
            agent.acting_net = net
            row[f"decision_ms_{name}"] = statistics.median(
                agent.decide(scenes[k % len(scenes)]).decision_ms for k in range(args.repeats))
            row[f"trunk_ms_{name}"] = statistics.median(trunk_ms(net.trunk, inputs, args.repeats // 2))
        result["rounds"].append(row)
        print(json.dumps(row), flush=True)
    for key in result["rounds"][0]:
        result[key] = statistics.median(r[key] for r in result["rounds"])
    atomic_write_json(Path(args.out), result)
    print(json.dumps({k: v for k, v in result.items() if k != "rounds"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
