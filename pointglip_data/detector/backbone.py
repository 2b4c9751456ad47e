"""Image side: a residual CNN and a feature pyramid (FPN) at strides 8, 16, 32.

Two backbones share torchvision's ResNet parameter names (`conv1`, `bn1`, `layerN.i.conv1`, `downsample.0`, ...):
- `small` (default): a two-conv stem and three one-block stages (about 0.6 M parameters), trained from scratch on
  CPU in minutes; depth renderings have little texture, so shape and depth edges carry the signal.
- `resnet18`: torchvision's ResNet-18 layout, so a torchvision-format checkpoint a user has on disk
  (`resnet18-*.pth`) loads into it with `load_backbone_weights`; nothing is downloaded.
"""

from __future__ import annotations

from pointglip_data.errors import ModelError, require

torch = require("torch", "detector")
nn = torch.nn
F = torch.nn.functional

STRIDES = (8, 16, 32)
BACKBONES = ("small", "resnet18")


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convolutions and a skip), downsampling by `stride`; torchvision's names."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = (
            None
            if stride == 1 and c_in == c_out
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        skip = x if self.downsample is None else self.downsample(x)
        return F.relu(out + skip, inplace=True)


def _layer(c_in: int, c_out: int, blocks: int, stride: int) -> nn.Sequential:
    return nn.Sequential(BasicBlock(c_in, c_out, stride), *[BasicBlock(c_out, c_out) for _ in range(blocks - 1)])


class Backbone(nn.Module):
    """(B, 3, H, W) image -> [C3, C4, C5] feature maps at strides 8, 16, 32 (channels in `out_channels`)."""

    def __init__(self, kind: str = "small", widths: tuple[int, ...] = (16, 32, 48, 96, 128), blocks: int = 1) -> None:
        super().__init__()
        if kind == "resnet18":
            self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.maxpool = nn.MaxPool2d(3, 2, 1)
            self.layer1 = _layer(64, 64, 2, 1)
            self.layer2 = _layer(64, 128, 2, 2)
            self.layer3 = _layer(128, 256, 2, 2)
            self.layer4 = _layer(256, 512, 2, 2)
            self.out_channels = (128, 256, 512)
        elif kind == "small":
            w = widths
            self.conv1 = nn.Conv2d(3, w[0], 3, 2, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(w[0])
            self.maxpool = nn.Sequential(
                nn.Conv2d(w[0], w[1], 3, 2, 1, bias=False), nn.BatchNorm2d(w[1]), nn.ReLU(True)
            )
            self.layer1 = nn.Identity()
            self.layer2 = _layer(w[1], w[2], blocks, 2)
            self.layer3 = _layer(w[2], w[3], blocks, 2)
            self.layer4 = _layer(w[3], w[4], blocks, 2)
            self.out_channels = tuple(w[2:])
        else:
            raise ModelError(f"backbone {kind!r} is not one of {list(BACKBONES)}")

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        x = self.maxpool(F.relu(self.bn1(self.conv1(images)), inplace=True))
        c3 = self.layer2(self.layer1(x))
        c4 = self.layer3(c3)
        return [c3, c4, self.layer4(c4)]


class FPN(nn.Module):
    """Feature pyramid: 1x1 laterals, top-down nearest upsampling and sums, a 3x3 smoothing conv per level."""

    def __init__(self, in_channels: tuple[int, ...], dim: int) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, dim, 1) for c in in_channels)
        self.smooth = nn.ModuleList(nn.Conv2d(dim, dim, 3, padding=1) for _ in in_channels)

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        laterals = [lat(f) for lat, f in zip(self.lateral, feats)]
        for i in range(len(laterals) - 1, 0, -1):
            up = F.interpolate(laterals[i], size=laterals[i - 1].shape[-2:], mode="nearest")
            laterals[i - 1] = laterals[i - 1] + up
        return [s(x) for s, x in zip(self.smooth, laterals)]


def load_backbone_weights(backbone: Backbone, path: str) -> int:
    """Load a torchvision-format state dict from disk into `backbone` (classifier `fc.*` ignored); returns the count.

    Every backbone tensor must be present with its shape, so a checkpoint of another architecture fails loudly.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises several types (pickle, zip, runtime) for foreign files
        raise ModelError(f"{path}: cannot read backbone weights ({type(exc).__name__})") from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ModelError(f"{path}: not a state dict")
    state = {k.removeprefix("module."): v for k, v in state.items() if not k.startswith("fc.")}
    own = backbone.state_dict()
    missing = [k for k in own if k not in state]
    wrong = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or wrong:
        what = f"missing {missing[:3]}" if missing else f"shape mismatch at {wrong[:3]}"
        raise ModelError(f"{path}: does not fit the backbone ({what})")
    backbone.load_state_dict({k: state[k] for k in own})
    return len(own)
