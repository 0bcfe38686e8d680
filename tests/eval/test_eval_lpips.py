"""LPIPS loading and calling code, with random weights saved to temporary files (no real weights here)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from v2g.errors import ConfigError, MissingWeightsError, ShapeError
from v2g.eval import LPIPS, AlexNetFeatures, VGG16Features, load_lpips
from v2g.eval.lpips import LPIPS_CHANNELS, load_state_dict_file


def _save_random_weights(tmp_path, net: str, seed: int = 0, prefix: str = "features."):
    torch.manual_seed(seed)
    feats = AlexNetFeatures() if net == "alex" else VGG16Features()
    backbone = {prefix + k: v for k, v in feats.state_dict().items()}
    backbone["classifier.1.weight"] = torch.zeros(2, 2)  # torchvision files carry the classifier: ignored
    heads = {f"lin{k}.model.1.weight": torch.rand(1, c, 1, 1) for k, c in enumerate(LPIPS_CHANNELS[net])}
    bpath, lpath = tmp_path / f"{net}_backbone.pth", tmp_path / f"{net}_lin.pth"
    torch.save(backbone, bpath)
    torch.save(heads, lpath)
    return bpath, lpath, feats.state_dict(), heads


def _reference_alex_lpips(x, y, sd, heads):
    """Slow independent LPIPS for AlexNet straight from the state dicts (functional convs)."""
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)

    def feats(img):
        h = ((img * 2 - 1) - shift) / scale
        out = []
        h = F.relu(F.conv2d(h, sd["0.weight"], sd["0.bias"], stride=4, padding=2))
        out.append(h)
        h = F.relu(F.conv2d(F.max_pool2d(h, 3, 2), sd["3.weight"], sd["3.bias"], padding=2))
        out.append(h)
        h = F.relu(F.conv2d(F.max_pool2d(h, 3, 2), sd["6.weight"], sd["6.bias"], padding=1))
        out.append(h)
        h = F.relu(F.conv2d(h, sd["8.weight"], sd["8.bias"], padding=1))
        out.append(h)
        h = F.relu(F.conv2d(h, sd["10.weight"], sd["10.bias"], padding=1))
        out.append(h)
        return out

    total = torch.zeros(x.shape[0])
    for k, (a, b) in enumerate(zip(feats(x), feats(y), strict=True)):
        na = a / (a.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        nb = b / (b.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        w = heads[f"lin{k}.model.1.weight"]
        total += ((na - nb) ** 2 * w).sum(1).mean(dim=(1, 2))
    return total


@pytest.fixture(scope="module")
def alex_files(tmp_path_factory):
    return _save_random_weights(tmp_path_factory.mktemp("lpips"), "alex")


@pytest.fixture(scope="module")
def vgg_files(tmp_path_factory):
    return _save_random_weights(tmp_path_factory.mktemp("lpips_vgg"), "vgg")


class TestAlexLPIPS:
    def test_matches_independent_reference(self, alex_files):
        bpath, lpath, sd, heads = alex_files
        model = load_lpips(bpath, lpath, net="alex")
        torch.manual_seed(1)
        x, y = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
        assert torch.allclose(model(x, y), _reference_alex_lpips(x, y, sd, heads), rtol=1e-4, atol=1e-6)

    def test_identity_symmetry_positivity(self, alex_files):
        model = load_lpips(*alex_files[:2])
        torch.manual_seed(2)
        x = torch.rand(3, 3, 64, 64)
        y = (x + 0.2 * torch.randn_like(x)).clamp(0, 1)
        assert torch.equal(model(x, x), torch.zeros(3))
        d_xy, d_yx = model(x, y), model(y, x)
        assert torch.allclose(d_xy, d_yx, rtol=1e-6) and (d_xy > 0).all()
        far = model(x, 1 - x)
        assert (far > d_xy).all()  # a bigger change is farther, for these weights at least

    def test_prefixless_backbone_and_head_key_variants(self, tmp_path):
        bpath, _, sd, heads = _save_random_weights(tmp_path, "alex", prefix="")
        lpath = tmp_path / "lin_nodropout.pth"
        torch.save({k.replace("model.1", "model.0"): v for k, v in heads.items()}, lpath)
        model = load_lpips(bpath, lpath)
        assert torch.equal(model.features[0].weight, sd["0.weight"])
        assert torch.equal(model.lins[4].weight, heads["lin4.model.1.weight"])

    def test_safetensors_files(self, alex_files, tmp_path):
        st = pytest.importorskip("safetensors.torch")
        bpath, lpath, sd, heads = alex_files
        b2, l2 = tmp_path / "alex.safetensors", tmp_path / "lin.safetensors"
        st.save_file({f"features.{k}": v.contiguous() for k, v in sd.items()}, str(b2))
        st.save_file(heads, str(l2))
        x, y = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
        assert torch.equal(load_lpips(b2, l2)(x, y), load_lpips(bpath, lpath)(x, y))

    def test_state_dict_wrapper_is_unwrapped(self, tmp_path):
        path = tmp_path / "ckpt.pt"
        torch.save({"state_dict": {"a": torch.ones(1)}}, path)
        assert list(load_state_dict_file(path, "x")) == ["a"]


def test_vgg_loads_and_runs(vgg_files):
    bpath, lpath, sd, _ = vgg_files
    model = load_lpips(bpath, lpath, net="vgg")
    assert torch.equal(model.features[28].weight, sd["28.weight"])
    x = torch.rand(1, 3, 32, 32)
    assert model(x, x).item() == 0.0 and model(x, x.flip(-1)).item() > 0


class TestErrors:
    def test_missing_paths(self, tmp_path):
        with pytest.raises(MissingWeightsError, match="missing: backbone_path, linear_path"):
            load_lpips(None, None)
        with pytest.raises(MissingWeightsError, match="LPIPS backbone weights not found"):
            load_lpips(tmp_path / "nope.pth", tmp_path / "nope2.pth")

    def test_wrong_backbone(self, alex_files, vgg_files, tmp_path):
        vgg_b = vgg_files[0]
        with pytest.raises(ConfigError, match="does not match torchvision's alex features"):
            load_lpips(vgg_b, alex_files[1], net="alex")
        junk = tmp_path / "junk.pth"
        torch.save({"encoder.weight": torch.ones(1)}, junk)
        with pytest.raises(ConfigError, match="has no 'features"):
            load_lpips(junk, alex_files[1])
        notsd = tmp_path / "list.pth"
        torch.save([1, 2], notsd)
        with pytest.raises(ConfigError, match="does not hold a state dict"):
            load_lpips(notsd, alex_files[1])

    def test_wrong_heads(self, alex_files, vgg_files, tmp_path):
        vgg_l = vgg_files[1]
        with pytest.raises(ConfigError, match="alex and vgg heads are not interchangeable"):
            load_lpips(alex_files[0], vgg_l, net="alex")
        bad = tmp_path / "bad_lin.pth"
        torch.save({"lin0.model.1.weight": torch.ones(1, 64, 1, 1)}, bad)
        with pytest.raises(ConfigError, match="lacks lin1.model.1.weight"):
            load_lpips(alex_files[0], bad)

    def test_bad_net_and_shapes(self):
        with pytest.raises(ConfigError, match="net must be 'alex' or 'vgg'"):
            LPIPS("squeeze")  # type: ignore[arg-type]
        with pytest.raises(
            ShapeError, match=r"LPIPS: expected pred and target of the same shape \(B, 3, H, W\)"
        ):
            LPIPS("alex")(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 32))
