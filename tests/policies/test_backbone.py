"""The ResNet18 backbone: folded frozen batch norm, local weight files, feature sizes."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import save_file
from torchvision.models import resnet18
from torchvision.ops import FrozenBatchNorm2d

from alohakit.policies.backbone import Backbone, build_backbone, feature_size
from alohakit.policies.cpu_inference import OneDNNBackbone, fold_backbone


def _randomize_batch_norms(backbone: Backbone, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    for module in backbone.modules():
        if isinstance(module, FrozenBatchNorm2d):
            c = module.weight.shape[0]
            module.weight.copy_(torch.rand(c, generator=g) + 0.5)
            module.bias.copy_(torch.randn(c, generator=g) * 0.1)
            module.running_mean.copy_(torch.randn(c, generator=g) * 0.1)
            module.running_var.copy_(torch.rand(c, generator=g) + 0.5)


@pytest.fixture
def images():
    return torch.randint(0, 256, (2, 3, 64, 96), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))


def _close(got: torch.Tensor, want: torch.Tensor) -> bool:
    # relative to the norm: random untrained nets reach large activations, where an
    # elementwise tolerance would flag plain fp32 rounding (measured ratios ~1e-6)
    return bool((got - want).norm() <= 1e-5 * want.norm())


def test_folded_batch_norm_equals_the_unfolded_modules(images):
    torch.manual_seed(0)
    backbone = Backbone(fold_batch_norm=True)
    _randomize_batch_norms(backbone)
    reference = Backbone(fold_batch_norm=False, channels_last=False)
    reference.load_state_dict(backbone.state_dict())
    folded = backbone(images)
    body = reference.body  # torchvision's own order: ReLU, then the max-pool
    x = body.maxpool(body.relu(body.bn1(body.conv1(reference.normalize(images)))))
    expected = body.layer4(body.layer3(body.layer2(body.layer1(x))))
    assert folded.shape == expected.shape == (2, 512, 2, 3)
    assert _close(folded, expected)
    # gradients reach the conv weights through the fold, as through the modules
    folded.square().sum().backward()
    expected.square().sum().backward()
    for name in ("conv1", "layer1.0.conv1", "layer4.1.conv2"):
        got = backbone.body.get_submodule(name).weight.grad
        want = reference.body.get_submodule(name).weight.grad
        assert _close(got, want), name


def test_inference_fold_equals_the_training_fold(images):
    torch.manual_seed(1)
    backbone = Backbone()
    _randomize_batch_norms(backbone, seed=1)
    with torch.no_grad():
        assert _close(fold_backbone(backbone)(images), backbone(images))
        features = OneDNNBackbone(fold_backbone(backbone), torch.float32)(images)
        assert features.layout == torch.strided and _close(features, backbone(images))


@pytest.mark.parametrize("suffix", [".pth", ".safetensors"])
def test_local_torchvision_weights_load(tmp_path, images, suffix):
    source = resnet18(weights=None)
    for name, buf in source.named_buffers():
        if "running_mean" in name:
            buf.normal_(0, 0.1)
    state = source.state_dict()
    path = tmp_path / f"resnet18{suffix}"
    if suffix == ".pth":
        torch.save(state, path)
    else:
        save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    backbone = build_backbone(str(path))
    torch.testing.assert_close(backbone.body.layer3[1].conv2.weight, state["layer3.1.conv2.weight"])
    torch.testing.assert_close(backbone.body.bn1.running_mean, state["bn1.running_mean"])


def test_missing_or_foreign_weights_are_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        build_backbone(str(tmp_path / "nope.pth"))
    path = tmp_path / "other.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "encoder.w": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="is not a torchvision resnet18 state dict"):
        build_backbone(str(path))


@pytest.mark.parametrize("dilation", [False, True])
@pytest.mark.parametrize("pixels", [32, 64, 100, 120, 160, 480, 640])
def test_feature_size_matches_the_network(pixels, dilation):
    with torch.no_grad():
        out = Backbone(dilation=dilation)(torch.zeros(1, 3, pixels, 32, dtype=torch.uint8))
    assert out.shape[2] == feature_size(pixels, dilation)


@pytest.mark.parametrize("fold", [True, False])
def test_dilated_last_stage_is_the_strided_one_at_every_pixel(images, fold):
    """A trous: the stride-16 map's even rows and columns are the stride-32 map, with the
    same weights (the odd ones are what the dilation adds), forward and backward."""
    torch.manual_seed(2)
    strided = Backbone(fold_batch_norm=fold)
    _randomize_batch_norms(strided, seed=2)
    dilated = Backbone(fold_batch_norm=fold, dilation=True)
    dilated.load_state_dict(strided.state_dict())  # the same keys and shapes: torchvision's
    coarse, fine = strided(images), dilated(images)
    assert coarse.shape == (2, 512, 2, 3) and fine.shape == (2, 512, 4, 6)
    assert _close(fine[:, :, ::2, ::2], coarse)
    assert not _close(fine[:, :, 1::2, 1::2], coarse)
    coarse.square().sum().backward()
    fine[:, :, ::2, ::2].square().sum().backward()
    for name in ("conv1", "layer4.0.conv1", "layer4.1.conv2"):
        assert _close(dilated.body.get_submodule(name).weight.grad, strided.body.get_submodule(name).weight.grad), name


def test_dilated_inference_copy_equals_the_training_model(images):
    torch.manual_seed(3)
    backbone = Backbone(dilation=True)
    _randomize_batch_norms(backbone, seed=3)
    with torch.no_grad():
        features = OneDNNBackbone(fold_backbone(backbone), torch.float32)(images)
        assert features.shape == (2, 512, 4, 6) and _close(features, backbone(images))


def test_images_are_normalized_with_imagenet_statistics(images):
    mean = torch.tensor((0.485, 0.456, 0.406)).view(1, 3, 1, 1)
    std = torch.tensor((0.229, 0.224, 0.225)).view(1, 3, 1, 1)
    torch.testing.assert_close(Backbone().normalize(images), (images.float() / 255 - mean) / std,
                               rtol=0, atol=1e-6)
