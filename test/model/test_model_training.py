"""Gradients, train/eval modes and a tiny training run."""

from __future__ import annotations

from modeltest_utils import random_window, small_config, SMALL_GEOMETRY
import torch

from bevrender_ros.geometry import PinholeCamera
from bevrender_ros.model import BevRenderNet


def test_every_parameter_gets_a_gradient(small_net: BevRenderNet) -> None:
    net = small_net.train()
    images, motions = random_window(2, 2, 3)
    target = torch.rand(2, 3, 64, 64)
    loss = (net(images, motions) - target).abs().mean()
    loss.backward()
    missing = [name for name, p in net.named_parameters()
               if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0]
    assert not missing, missing


def test_history_gradients_follow_the_option(rig: list[PinholeCamera], attention: str) -> None:
    images, motions = random_window(1, 3, 3)
    for backprop, expect in ((False, False), (True, True)):
        torch.manual_seed(0)
        net = BevRenderNet(SMALL_GEOMETRY, rig, small_config(attention,
                                                             backprop_history=backprop))
        x = images.clone().requires_grad_(True)
        net(x, motions).mean().backward()
        assert x.grad is not None
        assert bool(x.grad[:, 0].abs().sum() > 0) is expect
        assert x.grad[:, -1].abs().sum() > 0


def test_forward_never_changes_the_mode(small_net: BevRenderNet) -> None:
    images, motions = random_window(1, 3, 3)
    net = small_net.eval()
    bn = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    before = [m.running_mean.clone() for m in bn]
    with torch.no_grad():
        first = net(images, motions)
        second = net(images, motions)
    assert not any(m.training for m in net.modules())
    assert all(torch.equal(a, m.running_mean) for a, m in zip(before, bn))
    assert torch.equal(first, second)                     # deterministic in eval mode
    net.train()
    net(images, motions)
    assert all(m.training for m in net.modules())


def test_tiny_training_run_lowers_the_loss(rig: list[PinholeCamera], attention: str) -> None:
    torch.manual_seed(0)
    net = BevRenderNet(SMALL_GEOMETRY, rig, small_config(attention)).train()
    images, motions = random_window(1, 2, 3, seed=1)
    # A smooth, structured target, like an aerial crop: a colour gradient with a bright square.
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 64), torch.linspace(0, 1, 64), indexing='ij')
    target = torch.stack([xx, yy, 0.5 * (xx + yy)]).unsqueeze(0)
    target[:, :, 20:40, 24:44] = 0.9
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = []
    for _ in range(40):
        opt.zero_grad()
        loss = (net(images, motions) - target).abs().mean()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-5:]) / 5 < 0.75 * sum(losses[:5]) / 5, losses
    assert losses[-1] < losses[0]
