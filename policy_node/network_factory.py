"""The network a NetworkConfig describes, whichever class runs it, and what one decision on it costs.

Apart from network.py because the classes build on it: the shared trunk (shared_trunk.py) imports the
rotated-input network's parts, and this module imports both.
"""

from __future__ import annotations

import torch

from .network import NetworkConfig, PixelQNetwork, RotationQNetwork
from .shared_trunk import SharedTrunkQNetwork


def make_network(cfg: NetworkConfig) -> RotationQNetwork:
    """The network `cfg` describes: what it rotates decides the class."""
    if cfg.rotate == "features":
        return SharedTrunkQNetwork(cfg)
    return PixelQNetwork(cfg)


def decision_macs(net: RotationQNetwork, grid_shape: tuple[int, int]) -> int:
    """Multiply-accumulates of the convolutions in one decision (every primitive and rotation of one state on
    a grid of `grid_shape`), as torch's FLOP counter counts them (2 FLOP per MAC; rotations, upsampling and
    the arg-max are not convolutions and are left out)."""
    from torch.utils.flop_counter import FlopCounterMode

    x = torch.zeros(1, net.cfg.in_channels, *grid_shape, device=net.device)
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        net.q_maps(x)
    return counter.get_total_flops() // 2
