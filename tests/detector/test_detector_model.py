"""The network, ATSS assignment and the losses on small inputs."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from pointglip_data.detector.assign import anchors_from_points, atss_assign, points_inside  # noqa: E402
from pointglip_data.detector.backbone import Backbone, load_backbone_weights  # noqa: E402
from pointglip_data.detector.config import ModelConfig  # noqa: E402
from pointglip_data.detector.head import location_grid  # noqa: E402
from pointglip_data.detector.losses import Targets, centerness_target, detection_loss, sigmoid_focal_loss  # noqa: E402
from pointglip_data.detector.model import GroundingDetector, scores_per_class  # noqa: E402
from pointglip_data.detector.prompt import build_caption  # noqa: E402
from pointglip_data.errors import ModelError  # noqa: E402

NAMES = ("car", "traffic cone", "pedestrian")


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return GroundingDetector(ModelConfig(image_max_side=128, class_names=NAMES))


def test_forward_shapes_and_prior(model):
    enc = model.text_encoder.encode(build_caption(list(NAMES)))
    images = torch.randint(0, 255, (2, 3, 64, 128), dtype=torch.uint8)
    with torch.no_grad():
        out = model.eval()(images, enc)
    n_loc = 8 * 16 + 4 * 8 + 2 * 4
    t = enc.features.shape[0]
    assert out.logits.shape == (2, n_loc, t) and out.ltrb.shape == (2, n_loc, 4) and out.centerness.shape == (2, n_loc)
    assert out.level_sizes == (128, 32, 8) and out.points.shape == (n_loc, 2)
    assert torch.all(out.ltrb > 0)
    # The alignment bias starts at the 0.01 prior (GLIP): every class starts near probability 0.01.
    probs = scores_per_class(out.logits, enc.positive_map)
    assert probs.shape == (2, n_loc, 3)
    assert 0.001 < float(probs.median()) < 0.05


def test_location_grid_centres():
    points, strides = location_grid([(2, 3), (1, 2)], (8, 16))
    assert points[:3].tolist() == [[4, 4], [12, 4], [20, 4]]
    assert points[6].tolist() == [8, 8] and strides.tolist() == [8] * 6 + [16] * 2


def test_atss_gives_every_box_positives_inside_it():
    points, strides = location_grid([(16, 32), (8, 16), (4, 8)], (8, 16, 32))
    gt = torch.tensor([[10.0, 12, 40, 50], [100, 20, 250, 120], [200, 60, 205, 66]])  # the last is tiny
    crowd = torch.tensor([[0.0, 100, 60, 128]])
    a = atss_assign(points, strides, [512, 128, 32], gt, crowd, anchor_scale=4.0, topk=9)
    for g in range(3):
        pos = (a.matched == g).nonzero()[:, 0]
        assert pos.numel() >= 1
        if g < 2:
            assert bool(points_inside(points[pos], gt[g : g + 1]).all())
    # The big box is learned on coarser levels than the small ones.
    assert strides[a.matched == 1].float().mean() > strides[a.matched == 0].float().mean()
    assert a.ignore.any() and not (a.ignore & (a.matched >= 0)).any()
    empty = atss_assign(points, strides, [512, 128, 32], torch.zeros((0, 4)), torch.zeros((0, 4)))
    assert bool((empty.matched == -1).all()) and not empty.ignore.any()


def test_anchors_are_squares_around_points():
    a = anchors_from_points(torch.tensor([[4.0, 4.0]]), torch.tensor([8.0]), 4.0)
    assert a.tolist() == [[-12, -12, 20, 20]]


def test_focal_loss_and_centerness_targets():
    logits = torch.tensor([3.0, -3.0])
    targets = torch.tensor([1.0, 0.0])
    easy = sigmoid_focal_loss(logits, targets)
    hard = sigmoid_focal_loss(-logits, targets)
    assert torch.all(easy < 0.01) and torch.all(hard > 10 * easy)
    ctr = centerness_target(torch.tensor([[5.0, 5.0], [1.0, 5.0]]), torch.tensor([[0.0, 0, 10, 10]] * 2))
    assert ctr[0] == pytest.approx(1.0) and ctr[1] == pytest.approx((1 / 9) ** 0.5)


def test_loss_decreases_when_fitting_one_image():
    torch.manual_seed(0)
    m = GroundingDetector(ModelConfig(image_max_side=128, class_names=NAMES))
    enc = m.text_encoder.encode(build_caption(list(NAMES)))
    img = np.zeros((64, 128, 3), np.uint8)
    img[20:50, 10:40] = 200
    img[30:60, 80:90] = 120
    images = torch.from_numpy(img).permute(2, 0, 1)[None]
    tgt = [Targets(torch.tensor([[10.0, 20, 40, 50], [80, 30, 90, 60]]), torch.tensor([0, 2]), torch.zeros((0, 4)))]
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=3e-3)
    losses = []
    for _ in range(25):
        out = m(images, enc)
        loss = detection_loss(out, tgt, enc.positive_map, enc.mask, anchor_scale=4.0, topk=9)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
        losses.append(float(loss["total"].detach()))
    assert all(np.isfinite(losses)) and losses[-1] < 0.6 * losses[0]


def test_resnet18_backbone_loads_a_torchvision_format_state_dict(tmp_path):
    torch.manual_seed(1)
    src = Backbone("resnet18")
    state = {k: v for k, v in src.state_dict().items()}
    state["fc.weight"] = torch.zeros(1000, 512)  # a torchvision checkpoint carries its classifier
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    dst = Backbone("resnet18")
    assert load_backbone_weights(dst, str(path)) == len(src.state_dict())
    assert torch.equal(dst.layer4[1].conv2.weight, src.layer4[1].conv2.weight)
    feats = dst.eval()(torch.zeros(1, 3, 64, 64))
    assert [f.shape[1] for f in feats] == [128, 256, 512]
    with pytest.raises(ModelError, match="does not fit"):
        load_backbone_weights(Backbone("small"), str(path))
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="cannot read"):
        load_backbone_weights(dst, str(tmp_path / "junk.pth"))
