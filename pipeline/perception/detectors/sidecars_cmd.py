"""``doorkit write-sidecars [--weights PT] [--refiner PT] [--ship-half SRC]``: (re)write the ONNX sidecars of a
HandleNet weights file and of its handle-box refiner (default: the shipped pair in ``weights/``).

A sidecar is the network exported to ONNX and tagged with the SHA-256 of the ``.pt`` it came
from and with the network's JSON config (the refiner's also with the SHA-256 of the HandleNet it
was trained on): ``runtime.py`` runs them without importing torch, and refuses any whose tags do
not match the ``.pt`` files beside them. ``train-detector`` and ``train-refiner`` write them too.

``--ship-half SRC`` first writes ``--weights`` from the training output SRC with its float tensors
stored as float16 (half the bytes; loaded back into float32), so the ``.pt`` and the sidecar
exported from it hold the same numbers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .runtime import WEIGHTS_DIR, file_sha256


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--weights", default=str(WEIGHTS_DIR / "handlenet.pt"), help="HandleNet weights (.pt)")
    parser.add_argument("--refiner", default=str(WEIGHTS_DIR / "handle_refiner.pt"),
                        help="refiner weights (.pt); 'none' to skip")
    parser.add_argument("--ship-half", default=None, metavar="SRC",
                        help="write --weights from the HandleNet weights SRC with float16 tensors, then its sidecar")


def run(args: argparse.Namespace) -> int:
    from .refiner import write_refiner_sidecar
    from .torch_detector import write_onnx_sidecar

    weights = Path(args.weights)
    if args.ship_half:
        from .torch_detector import write_half_weights

        write_half_weights(Path(args.ship_half), weights)
    if not weights.is_file():
        raise ValueError(f"weights: no file {weights}")
    written = [write_onnx_sidecar(weights)]
    if args.refiner != "none":
        refiner = Path(args.refiner)
        if not refiner.is_file():
            raise ValueError(f"refiner: no file {refiner}")
        written.append(write_refiner_sidecar(refiner))
    print(json.dumps([{"onnx": str(p), "bytes": p.stat().st_size, "sha256": file_sha256(p)} for p in written]))
    return 0
