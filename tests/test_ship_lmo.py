"""``tools/ship_lmo.py``'s weight averaging ("model soup"): a weighted mean, tensor by tensor, of
networks that continued the same weights, read from checkpoints or weights files, with the amodal
head started from the segmentation where a file has none."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import require

torch = require("torch")

from kdfvote.checkpoint import save_checkpoint  # noqa: E402
from kdfvote.model import KDFNet, load_model  # noqa: E402
from kdfvote.weights import save_weights  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from ship_lmo import average_into, main  # noqa: E402

LITE = {"backbone": "efficientnet-lite0", "decoder": {"width": 32}}


def _net(seed: int, amodal: bool = True, width: int = 32) -> KDFNet:
    torch.manual_seed(seed)
    net = KDFNet(4, num_objects=2, obj_ids=[3, 7], amodal=amodal,
                 backbone="efficientnet-lite0", decoder={"width": width})  # fmt: skip
    with torch.no_grad():  # BatchNorm statistics that differ between the networks
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.normal_()
                m.running_var.uniform_(0.5, 2.0)
    return net.eval()


def _save(net: KDFNet, path: Path) -> str:
    kp = np.random.default_rng(1).normal(0, 30, (2, 4, 3))
    return save_checkpoint(path, net, input_size=(64, 64), keypoints_3d=kp)


def _floats(net: KDFNet) -> dict:
    return {k: v.double() for k, v in net.state_dict().items() if v.is_floating_point()}


def test_the_weighted_mean_of_each_tensor(tmp_path):
    a, b, c = _net(0), _net(1), _net(2)
    paths = [_save(b, tmp_path / "b.pt"), _save(c, tmp_path / "c.pt")]
    fa, fb, fc = _floats(a), _floats(b), _floats(c)
    steps = {k: v.clone() for k, v in a.state_dict().items() if not v.is_floating_point()}
    average_into(a, paths, [2, 1, 1])
    got = _floats(a)
    for k in fa:
        want = (2 * fa[k] + fb[k] + fc[k]) / 4
        torch.testing.assert_close(got[k], want, atol=1e-6, rtol=1e-5, msg=k)
    assert any("running_mean" in k for k in got)
    for k, v in steps.items():  # BatchNorm's step counts stay the model's
        assert torch.equal(a.state_dict()[k], v)


def test_uniform_by_default_and_from_a_weights_file(tmp_path):
    a, b = _net(0), _net(1)
    ck = _save(b, tmp_path / "b.pt")
    weights = tmp_path / "b-weights.pt"
    save_weights(weights, load_model(ck), dict(load_model(ck).checkpoint_meta), int8=False)
    fa, fb = _floats(a), _floats(load_model(weights))  # float16 in the file
    average_into(a, [str(weights)])
    got = _floats(a)
    for k in fa:
        torch.testing.assert_close(got[k], (fa[k] + fb[k]) / 2, atol=1e-6, rtol=1e-5, msg=k)


def test_a_file_without_the_amodal_head_joins_with_it_from_its_segmentation(tmp_path):
    a, plain = _net(0), _net(1, amodal=False)
    path = _save(plain, tmp_path / "plain.pt")
    started = _net(5)
    started.load_pretrained(path)  # the head from the plain network's segmentation
    fa, fs = _floats(a), _floats(started)
    average_into(a, [path])
    got = _floats(a)
    for k in ("amodal_head.weight", "amodal_head.bias", "head.weight"):
        torch.testing.assert_close(got[k], (fa[k] + fs[k]) / 2, atol=1e-6, rtol=1e-5, msg=k)
    assert not torch.allclose(fs["amodal_head.weight"], _floats(_net(5))["amodal_head.weight"])


def test_another_network_is_refused_naming_the_file(tmp_path):
    a = _net(0)
    before = _floats(a)
    path = _save(_net(1, width=48), tmp_path / "wide.pt")
    with pytest.raises(SystemExit, match=r"--average: .*wide\.pt is not the same network"):
        average_into(a, [path])
    for k, v in _floats(a).items():  # the model is left as it was
        assert torch.equal(v, before[k])
    with pytest.raises(SystemExit, match="--weights: expected 2 non-negative"):
        average_into(a, [_save(_net(1), tmp_path / "b.pt")], [1, float("nan")])


def test_the_cli_checks_the_count_of_weights(tmp_path, capsys):
    path = _save(_net(0), tmp_path / "a.pt")
    with pytest.raises(SystemExit):
        main([path, "--average", path, "--weights", "1", "2", "3", "--out", str(tmp_path / "o")])
    assert "--weights: expected 2 weights" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
