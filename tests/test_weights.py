"""Compact weight files: round trip, int8 error bound, digest check, the shipped swab model."""

from __future__ import annotations

import pytest

from conftest import require

torch = require("torch")

from kdfvote.model import KDFNet, load_model  # noqa: E402
from kdfvote.weights import INT8_MIN_ELEMENTS, max_int8_error, save_weights  # noqa: E402

META = {
    "object": {"name": "thing", "keypoints_3d": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]},
    "input_size": [64, 64],
    "config": {"max_distance": 64.0, "crop": "object"},
}


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return KDFNet(4, r=12.0).eval()


def test_round_trip_is_compact_and_close(net, tmp_path):
    path = save_weights(tmp_path / "w.pt", net, META)
    full = sum(v.numel() * 4 for v in net.state_dict().values() if v.is_floating_point())
    assert (tmp_path / "w.pt").stat().st_size < 0.45 * full
    back = load_model(path)
    assert back.r == 12.0 and back.checkpoint_meta["config"]["max_distance"] == 64.0
    assert back.checkpoint_meta["object"]["name"] == "thing"
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        a, b = net(x)["kdf"], back(x)["kdf"]
    assert torch.allclose(a, b, atol=0.05 * float(a.abs().max()))
    assert max_int8_error(net.state_dict()) <= 0.5 / 127 + 1e-6
    assert any(v.numel() > INT8_MIN_ELEMENTS for v in net.state_dict().values())


def test_corruption_is_refused(net, tmp_path):
    path = tmp_path / "w.pt"
    save_weights(path, net, META)
    blob = bytearray(path.read_bytes())
    mid = len(blob) // 2
    blob[mid : mid + 64] = bytes(64)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(blob))
    with pytest.raises(ValueError, match="bad.pt"):
        load_model(bad)


def test_not_a_file(tmp_path):
    with pytest.raises(ValueError, match="not a file"):
        load_model(tmp_path / "missing.pt")


def test_unknown_pretrained_name():
    from kdfvote.weights import pretrained_path

    with pytest.raises(ValueError, match="swab"):
        pretrained_path("nope")


def test_shipped_name_a_file_wins(tmp_path, monkeypatch):
    from pathlib import Path

    from kdfvote.weights import shipped_name

    monkeypatch.chdir(tmp_path)
    assert shipped_name("swab") == "swab" and shipped_name(Path("lmo")) == "lmo"
    assert shipped_name("swab.pt") is None and shipped_name("nope") is None
    (tmp_path / "swab").write_bytes(b"")  # a file of that name is that file
    assert shipped_name("swab") is None


def test_a_network_without_its_records_is_refused_and_ddp_is_unwrapped(net, tmp_path):
    from kdfvote.checkpoint import savable, save_checkpoint

    class Wrapped(torch.nn.Module):  # what DistributedDataParallel looks like here: .module
        def __init__(self, module):
            super().__init__()
            self.module = module

    assert savable(Wrapped(net)) is net
    for save in (save_weights, save_checkpoint):
        args = (META,) if save is save_weights else ()
        with pytest.raises(TypeError, match="backbone_name"):
            save(tmp_path / "x.pt", torch.nn.Linear(2, 2), *args)
    assert not (tmp_path / "x.pt").exists()
