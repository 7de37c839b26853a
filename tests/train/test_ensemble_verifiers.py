"""``train/ensemble_verifiers.py``: members in, one ensemble file out, nothing overwritten."""

from __future__ import annotations

import pytest
import torch

from spikefuse.detect.verify import BoxVerifier, VerifierEnsemble, load_verifier, save_verifier
from tests.conftest import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("train/ensemble_verifiers.py")


def test_writes_an_ensemble_of_the_members_and_protects_files(tmp_path, script):
    torch.manual_seed(0)
    a, b = BoxVerifier(crop_size=16, width=2).eval(), BoxVerifier(crop_size=32, width=2).eval()
    pa, pb = save_verifier(a, tmp_path / "a.pt"), save_verifier(b, tmp_path / "b.pt")
    out = tmp_path / "ens.pt"
    assert script.main([str(pa), str(pb), "--flip", "--save", str(out)]) == 0
    ens = load_verifier(out)
    assert isinstance(ens, VerifierEnsemble) and ens.flip and len(ens.members) == 2
    image = torch.rand(3, 40, 40, generator=torch.Generator().manual_seed(1))
    boxes = torch.tensor([[4.0, 4.0, 20.0, 24.0]])
    expect = VerifierEnsemble([a, b], flip=True).probabilities(image, boxes)
    assert torch.equal(ens.probabilities(image, boxes), expect)
    before = out.read_bytes()
    with pytest.raises(ValueError, match="--overwrite"):
        script.main([str(pa), "--save", str(out)])
    assert out.read_bytes() == before
    assert script.main([str(pa), "--save", str(out), "--overwrite"]) == 0
    assert not load_verifier(out).flip
    with pytest.raises(ValueError, match="one of the members"):
        script.main([str(pa), str(pb), "--save", str(pb), "--overwrite"])
    assert isinstance(load_verifier(pb), BoxVerifier)
    with pytest.raises(ValueError, match="ensemble already"):
        script.main([str(out), "--save", str(tmp_path / "e2.pt")])
