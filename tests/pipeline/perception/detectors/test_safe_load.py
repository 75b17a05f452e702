"""Weights and checkpoints load with ``torch.load(weights_only=True)``: a file that pickles code is
refused with a clear ValueError and nothing in it runs (the train-detector job's --init / --checkpoint
paths, the detector's and the refiner's weights)."""

import builtins

import pytest
import torch
from test_detector_dataset import write_doordetect

from pipeline.cli import main
from pipeline.perception.detectors.model import load_torch_file
from pipeline.perception.detectors.refiner import load_refiner
from pipeline.perception.detectors.torch_detector import DEFAULT_WEIGHTS, TorchHandleDetector, load_handlenet


class _WritesAFile:
    """Unpickled, this calls exec(...), which writes ``marker``: what a hostile weights file does."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return builtins.exec, (f"open({self.marker!r}, 'w').write('code ran')",)


@pytest.fixture
def hostile(tmp_path):
    """A weights-shaped file (format, config, state_dict) whose metadata runs code when unpickled."""
    marker = tmp_path / "pwned.txt"
    path = tmp_path / "hostile.pt"
    blob = load_torch_file(DEFAULT_WEIGHTS, "weights")
    torch.save({**blob, "metadata": {"note": _WritesAFile(marker)}}, path)
    # the payload is live: an unsafe load runs it (so the refusals below are the loader's doing)
    torch.load(path, weights_only=False)
    assert marker.read_text() == "code ran"
    marker.unlink()
    return path, marker


def test_a_file_that_pickles_code_is_refused_unrun(hostile):
    path, marker = hostile
    with pytest.raises(ValueError, match="holds more than tensors and plain data"):
        load_torch_file(path, "init")
    with pytest.raises(ValueError, match="weights_path"):
        TorchHandleDetector(path, refiner=None, num_threads=1)
    with pytest.raises(ValueError, match="refiner"):
        load_refiner(path)
    assert not marker.exists()


def test_train_detector_refuses_a_hostile_init_and_checkpoint(hostile, tmp_path, capsys):
    path, marker = hostile
    data = tmp_path / "data"
    write_doordetect(data, n=6, seed=4)
    common = ["--data", str(data), "--out", str(tmp_path / "w.pt"), "--epochs", "1", "--input-size", "64",
              "--batch", "2", "--threads", "1"]
    for extra in (["--init", str(path), "--checkpoint", str(tmp_path / "c.ckpt")],
                  ["--resume", "--checkpoint", str(path)]):
        capsys.readouterr()
        code = main(["train-detector", *common, *extra])
        err = capsys.readouterr().err
        assert code == 2, err
        assert "holds more than tensors and plain data" in err and "code" in err
        assert not marker.exists()


def test_shipped_weights_load_with_weights_only():
    net, metadata = load_handlenet(DEFAULT_WEIGHTS)
    assert metadata["input_size"] == net.config.input_size == 416
    refiner = load_refiner(DEFAULT_WEIGHTS.with_name("handle_refiner.pt"), backend="torch")
    assert refiner.metadata["detector_weights"] == DEFAULT_WEIGHTS.name


def test_garbage_is_not_a_torch_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a zip, not a pickle")
    with pytest.raises(ValueError, match="init: .* is not a torch"):
        load_torch_file(bad, "init")
    with pytest.raises(ValueError, match="init: no file at"):
        load_torch_file(tmp_path / "missing.pt", "init")


def test_weights_that_do_not_match_their_architecture_are_refused_naming_the_tensor(tmp_path):
    blob = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    blob["config"]["neck"] = "pan"  # the residual weights were trained with the FPN neck
    bad = tmp_path / "pan_claims.pt"
    torch.save(blob, bad)
    with pytest.raises(ValueError, match=r"does not match its recorded architecture .*neck pan.*no tensor"):
        load_handlenet(bad)
    blob["config"]["backbone"] = "resnet50"
    torch.save(blob, bad)
    with pytest.raises(ValueError, match="architecture doorkit cannot build"):
        load_handlenet(bad)


def test_an_unknown_shipped_network_is_refused():
    from pipeline.perception.detectors.shipped import load_default_detector

    with pytest.raises(ValueError, match="no shipped detector network named 'yolo9'"):
        load_default_detector(network="yolo9")


def test_half_precision_shipping_halves_the_file_and_keeps_the_boxes(tmp_path):
    import numpy as np
    from handlenet_files import write_random_handlenet

    from pipeline.perception.detectors.torch_detector import write_half_weights

    full = write_random_handlenet(tmp_path / "full.pt", seed=2, input_size=128)
    half = write_half_weights(full, tmp_path / "half.pt")
    assert half.stat().st_size < 0.6 * full.stat().st_size
    assert load_handlenet(half)[1]["stored_as"] == "float16"
    image = np.random.default_rng(0).integers(0, 255, (96, 160, 3), dtype=np.uint8)
    a = TorchHandleDetector(full, backend="torch", refiner=None, num_threads=1, score_threshold=0.05)
    b = TorchHandleDetector(half, backend="torch", refiner=None, num_threads=1, score_threshold=0.05)
    (boxes_a, scores_a, _), (boxes_b, scores_b, _) = a.predict(image), b.predict(image)
    assert len(scores_a) > 0
    n = min(len(scores_a), len(scores_b), 10)
    np.testing.assert_allclose(scores_b[:n], scores_a[:n], atol=2e-2)
    np.testing.assert_allclose(boxes_b[:n], boxes_a[:n], atol=1.5)
